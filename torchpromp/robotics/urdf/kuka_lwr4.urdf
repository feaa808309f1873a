<?xml version="1.0"?>
<!--
KUKA LWR 4+ (7-DoF light-weight robot), kinematic model only (no meshes, no real
dynamics).  Written for torchpromp from the publicly available kinematic parameters:
the KUKA LWR 4+ specification sheet and the DH table as commonly published (the same
link lengths as the community kuka-lwr ROS description):
  d1 = 0.3105 m (base to shoulder), d3 = 0.400 m (shoulder to elbow),
  d5 = 0.390 m (elbow to wrist),    d7 = 0.078 m (wrist to flange),
  joint axes z, -y, z, y, z, -y, z (base frame, q = 0),
  joint limits +-170, 120, 170, 120, 170, 120, 170 deg,
  max. joint speeds (informational, unused by torchpromp) 110, 110, 128, 128, 204, 184, 184 deg/s,
  max. joint torques 176, 176, 100, 100, 100, 38, 38 Nm.
Frames: all joint origins lie on the base z axis at q = 0 (no rotation offsets), so the
arm points straight up at q = 0.  Joint 1 sits 0.11 m above the base plate, joint 2 at the
shoulder (0.3105 m), joint 3 on the upper arm (0.5105 m), joint 4 at the elbow (0.7105 m),
joint 5 on the forearm (0.9105 m), joints 6 and 7 at the wrist (1.1005 m) and the flange
0.078 m above the wrist (1.1785 m).  Joints 1, 3, 5, 7 rotate about their segment's axis,
so where they sit along it does not change the geometry.
-->
<robot name="kuka_lwr4">
  <link name="kuka_lwr4_link_0">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 1: axis 0 0 1, origin at z = 0.1100 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_1" type="revolute">
    <parent link="kuka_lwr4_link_0"/>
    <child link="kuka_lwr4_link_1"/>
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.9198621771937625" effort="176"/>
  </joint>
  <link name="kuka_lwr4_link_1">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 2: axis 0 -1 0, origin at z = 0.3105 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_2" type="revolute">
    <parent link="kuka_lwr4_link_1"/>
    <child link="kuka_lwr4_link_2"/>
    <origin xyz="0 0 0.2005" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.9198621771937625" effort="176"/>
  </joint>
  <link name="kuka_lwr4_link_2">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 3: axis 0 0 1, origin at z = 0.5105 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_3" type="revolute">
    <parent link="kuka_lwr4_link_2"/>
    <child link="kuka_lwr4_link_3"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="2.234021442552742" effort="100"/>
  </joint>
  <link name="kuka_lwr4_link_3">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 4: axis 0 1 0, origin at z = 0.7105 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_4" type="revolute">
    <parent link="kuka_lwr4_link_3"/>
    <child link="kuka_lwr4_link_4"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="2.234021442552742" effort="100"/>
  </joint>
  <link name="kuka_lwr4_link_4">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 5: axis 0 0 1, origin at z = 0.9105 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_5" type="revolute">
    <parent link="kuka_lwr4_link_4"/>
    <child link="kuka_lwr4_link_5"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="3.5604716740684323" effort="100"/>
  </joint>
  <link name="kuka_lwr4_link_5">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 6: axis 0 -1 0, origin at z = 1.1005 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_6" type="revolute">
    <parent link="kuka_lwr4_link_5"/>
    <child link="kuka_lwr4_link_6"/>
    <origin xyz="0 0 0.19" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="3.2114058236695664" effort="38"/>
  </joint>
  <link name="kuka_lwr4_link_6">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- joint 7: axis 0 0 1, origin at z = 1.1005 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_7" type="revolute">
    <parent link="kuka_lwr4_link_6"/>
    <child link="kuka_lwr4_link_7"/>
    <origin xyz="0 0 0.0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="3.2114058236695664" effort="38"/>
  </joint>
  <link name="kuka_lwr4_link_7">
    <!-- placeholder inertial block (parsers want one); not for dynamics -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <!-- flange (tool mounting plate), fixed: origin at z = 1.1785 m above the base at q = 0 -->
  <joint name="kuka_lwr4_joint_flange" type="fixed">
    <parent link="kuka_lwr4_link_7"/>
    <child link="kuka_lwr4_flange"/>
    <origin xyz="0 0 0.078" rpy="0 0 0"/>
  </joint>
  <link name="kuka_lwr4_flange"/>
</robot>
