<?xml version="1.0"?>
<!-- The arm of Wang, Jia, Xi & Buether (Table I), modified for elbowroom's tests: NOT an SRS arm, joint 6 origin is moved
     0.02 m along x, so the wrist axes 5, 6, 7 miss a common point. Otherwise in the DH
     convention: joint i's origin is Tz(d_{i-1}) Rx(alpha_{i-1}), its axis is z, so URDF joint
     values are the DH angles. alpha = -90, 90, -90, 90, -90, 90, 0 deg;
     d = 0.300, 0, 0.328, 0, 0.2765, 0, 0.380 m. No limits in the paper: continuous joints. -->
<robot name="offset_wrist">
  <link name="base_link"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="link3"/>
  <link name="link4"/>
  <link name="link5"/>
  <link name="link6"/>
  <link name="link7"/>
  <link name="flange"/>
  <joint name="j1" type="continuous"><parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j2" type="continuous"><parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.300" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j3" type="continuous"><parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j4" type="continuous"><parent link="link3"/><child link="link4"/>
    <origin xyz="0 0 0.328" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j5" type="continuous"><parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j6" type="continuous"><parent link="link5"/><child link="link6"/>
    <origin xyz="0.02 0 0.2765" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j7" type="continuous"><parent link="link6"/><child link="link7"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="flange_joint" type="fixed"><parent link="link7"/><child link="flange"/>
    <origin xyz="0 0 0.380" rpy="0 0 0"/></joint>
</robot>
