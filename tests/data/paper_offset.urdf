<?xml version="1.0"?>
<!-- The paper's arm with joint conventions that differ from DH, for elbowroom's tests:
     base_link -> mount (fixed, xyz 0.1 -0.2 0.05, yaw 0.3), joint 2 axis -z (q_dh2 = -q2),
     joint 4 zero offset (q_dh4 = q4 + pi/2: joint 5's origin is Rz(pi/2) Rx(pi/2)),
     joint 7 axis -z, and a tool frame rotated about the flange. -->
<robot name="paper_offset">
  <link name="base_link"/>
  <link name="mount"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="link3"/>
  <link name="link4"/>
  <link name="link5"/>
  <link name="link6"/>
  <link name="link7"/>
  <link name="flange"/>
  <link name="tool"/>
  <joint name="mount_joint" type="fixed"><parent link="base_link"/><child link="mount"/>
    <origin xyz="0.1 -0.2 0.05" rpy="0 0 0.3"/></joint>
  <joint name="a1" type="revolute"><parent link="mount"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="100" velocity="1.5"/></joint>
  <joint name="a2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.300" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="-2.0" upper="2.0" effort="100" velocity="1.5"/></joint>
  <joint name="a3" type="revolute"><parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="100" velocity="1.7"/></joint>
  <joint name="a4" type="revolute"><parent link="link3"/><child link="link4"/>
    <origin xyz="0 0 0.328" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.5" upper="1.0" effort="100" velocity="1.3"/></joint>
  <joint name="a5" type="revolute"><parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 1.5707963267948966"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="100" velocity="2.2"/></joint>
  <joint name="a6" type="revolute"><parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.2765" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="100" velocity="2.3"/></joint>
  <joint name="a7" type="continuous"><parent link="link6"/><child link="link7"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 -1"/>
    <limit effort="100" velocity="2.3"/></joint>
  <joint name="flange_joint" type="fixed"><parent link="link7"/><child link="flange"/>
    <origin xyz="0 0 0.380" rpy="0 0 0"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="flange"/><child link="tool"/>
    <origin xyz="0.01 0.02 0.15" rpy="0.2 -0.1 0.4"/></joint>
</robot>
