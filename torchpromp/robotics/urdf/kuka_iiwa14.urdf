<?xml version="1.0"?>
<!--
KUKA LBR iiwa 14 R820 (7-DoF), kinematic model only (no meshes, no real dynamics).
Written for torchpromp from the publicly available kinematic parameters: KUKA LBR iiwa
14 R820 specification sheet and the DH table as commonly published (the same link
lengths as the community iiwa_stack ROS description):
  d1 = 0.360 m (base to shoulder), d3 = 0.420 m (shoulder to elbow),
  d5 = 0.400 m (elbow to wrist),   d7 = 0.126 m (wrist to flange),
  joint axes z, y, z, -y, z, y, z (base frame, q = 0),
  joint limits +-170, 120, 170, 120, 170, 120, 175 deg,
  max. joint speeds (informational, unused by torchpromp) 85, 85, 100, 75, 130, 135, 135 deg/s,
  max. joint torques 320, 320, 176, 176, 110, 40, 40 Nm.
Frames: all joint origins lie on the base z axis at q = 0 (no rotation offsets), so the
arm points straight up at q = 0.  Joint 1 sits 0.1575 m above the base plate, joint 2 at
the shoulder (0.360 m), joint 3 on the upper arm (0.5645 m), joint 4 at the elbow
(0.780 m), joint 5 on the forearm (0.9645 m), joints 6 and 7 at the wrist (1.180 m) and
the flange 0.126 m above the wrist (1.306 m).  Joints 1, 3, 5, 7 rotate about their
segment's axis, so where they sit along it does not change the geometry.
-->
<robot name="kuka_iiwa14">
  <link name="kuka_iiwa14_link_0">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 1: axis 0 0 1, origin at z = 0.1575 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_1" type="revolute">
    <parent link="kuka_iiwa14_link_0"/>
    <child link="kuka_iiwa14_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.4835298641951802" effort="320"/>
  </joint>
  <link name="kuka_iiwa14_link_1">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 2: axis 0 1 0, origin at z = 0.3600 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_2" type="revolute">
    <parent link="kuka_iiwa14_link_1"/>
    <child link="kuka_iiwa14_link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.4835298641951802" effort="320"/>
  </joint>
  <link name="kuka_iiwa14_link_2">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 3: axis 0 0 1, origin at z = 0.5645 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_3" type="revolute">
    <parent link="kuka_iiwa14_link_2"/>
    <child link="kuka_iiwa14_link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.7453292519943295" effort="176"/>
  </joint>
  <link name="kuka_iiwa14_link_3">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 4: axis 0 -1 0, origin at z = 0.7800 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_4" type="revolute">
    <parent link="kuka_iiwa14_link_3"/>
    <child link="kuka_iiwa14_link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.3089969389957472" effort="176"/>
  </joint>
  <link name="kuka_iiwa14_link_4">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 5: axis 0 0 1, origin at z = 0.9645 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_5" type="revolute">
    <parent link="kuka_iiwa14_link_4"/>
    <child link="kuka_iiwa14_link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="2.2689280275926285" effort="110"/>
  </joint>
  <link name="kuka_iiwa14_link_5">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 6: axis 0 1 0, origin at z = 1.1800 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_6" type="revolute">
    <parent link="kuka_iiwa14_link_5"/>
    <child link="kuka_iiwa14_link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="2.356194490192345" effort="40"/>
  </joint>
  <link name="kuka_iiwa14_link_6">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 7: axis 0 0 1, origin at z = 1.1800 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_7" type="revolute">
    <parent link="kuka_iiwa14_link_6"/>
    <child link="kuka_iiwa14_link_7"/>
    <origin xyz="0 0 0.0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543261909900767" upper="3.0543261909900767" velocity="2.356194490192345" effort="40"/>
  </joint>
  <link name="kuka_iiwa14_link_7">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- flange (tool mounting plate), fixed: origin at z = 1.3060 m above the base at q = 0 -->
  <joint name="kuka_iiwa14_joint_flange" type="fixed">
    <parent link="kuka_iiwa14_link_7"/>
    <child link="kuka_iiwa14_flange"/>
    <origin xyz="0 0 0.126" rpy="0 0 0"/>
  </joint>
  <link name="kuka_iiwa14_flange"/>
</robot>
