<?xml version="1.0"?>
<!-- The kinematics of the KUKA LBR iiwa 7 as published in lbr-stack/lbr_fri_ros2_stack
     (lbr_description/urdf/iiwa7/iiwa7_description.xacro and joint_limits.yaml, commit
     3a770856834ef109795d890657b26f60763a55ec): joint origins, axes and limits only (no inertia, meshes or
     controllers); limits converted from degrees. Joints A1..A7 are KUKA's axis names; link_ee is
     that description's flange frame. Used to check the `iiwa7` preset's conventions.

     Copyright (c) 2023 Martin Huber. MIT License: Permission is hereby granted, free of charge, to
     any person obtaining a copy of this software and associated documentation files (the
     "Software"), to deal in the Software without restriction, including without limitation the
     rights to use, copy, modify, merge, publish, distribute, sublicense, and/or sell copies of the
     Software, and to permit persons to whom the Software is furnished to do so, subject to the
     following conditions: The above copyright notice and this permission notice shall be included
     in all copies or substantial portions of the Software. THE SOFTWARE IS PROVIDED "AS IS",
     WITHOUT WARRANTY OF ANY KIND, EXPRESS OR IMPLIED. -->
<robot name="lbr_iiwa7">
  <link name="link_0"/>
  <joint name="A1" type="revolute">
    <origin rpy="0 0 0" xyz="0.0 0.0 0.1475"/>
    <parent link="link_0"/>
    <child link="link_1"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="200" lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.710422666954443"/>
  </joint>
  <link name="link_1"/>
  <joint name="A2" type="revolute">
    <origin rpy="0 0 0" xyz="0.0 -0.0105 0.1925"/>
    <parent link="link_1"/>
    <child link="link_2"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="200" lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.710422666954443"/>
  </joint>
  <link name="link_2"/>
  <joint name="A3" type="revolute">
    <origin rpy="0 0 0" xyz="0.0 0.0105 0.2075"/>
    <parent link="link_2"/>
    <child link="link_3"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="200" lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.7453292519943295"/>
  </joint>
  <link name="link_3"/>
  <joint name="A4" type="revolute">
    <origin rpy="0 0 0" xyz="0.0 0.0105 0.1925"/>
    <parent link="link_3"/>
    <child link="link_4"/>
    <axis xyz="0.0 -1.0 0.0"/>
    <limit effort="200" lower="-2.0943951023931953" upper="2.0943951023931953" velocity="2.2689280275926285"/>
  </joint>
  <link name="link_4"/>
  <joint name="A5" type="revolute">
    <origin rpy="0 0 0" xyz="0.0 -0.0105 0.2075"/>
    <parent link="link_4"/>
    <child link="link_5"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="200" lower="-2.9670597283903604" upper="2.9670597283903604" velocity="2.443460952792061"/>
  </joint>
  <link name="link_5"/>
  <joint name="A6" type="revolute">
    <origin rpy="0 0 0" xyz="0.0 -0.0707 0.1925"/>
    <parent link="link_5"/>
    <child link="link_6"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="200" lower="-2.0943951023931953" upper="2.0943951023931953" velocity="3.141592653589793"/>
  </joint>
  <link name="link_6"/>
  <joint name="A7" type="revolute">
    <origin rpy="0 0 0" xyz="0.0 0.0707 0.091"/>
    <parent link="link_6"/>
    <child link="link_7"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="200" lower="-3.0543261909900763" upper="3.0543261909900763" velocity="3.141592653589793"/>
  </joint>
  <link name="link_7"/>
  <joint name="joint_ee" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 0.035"/>
    <parent link="link_7"/>
    <child link="link_ee"/>
  </joint>
  <link name="link_ee"/>
</robot>
