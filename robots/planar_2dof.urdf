<?xml version="1.0"?>
<!--
  planar_2dof: the project's two-link planar arm for the paper's Section VI.

  The arm moves in the vertical x-z plane of its base, so gravity (-z) acts on
  both joints. Both joints turn about -y: q = (0, 0) is the arm stretched
  horizontally along +x, and a positive angle lifts the link towards +z, so the
  tip is at (l1 c1 + l2 c12, l1 s1 + l2 s12) in the base's (x, z).

  Parameters (SI units), uniform solid boxes of square cross-section w x w:
    link 1: length l1 = 0.40 m, mass m1 = 2.0 kg, COM at r1 = 0.20 m
    link 2: length l2 = 0.30 m, mass m2 = 1.2 kg, COM at r2 = 0.15 m
    width  w = 0.05 m
    inertia about the COM, joint axis: I = m (l^2 + w^2) / 12
      I1 = 2.0 (0.16 + 0.0025) / 12 = 0.027083333 kg m^2
      I2 = 1.2 (0.09 + 0.0025) / 12 = 0.00925    kg m^2
    other principal inertias: about the link axis m w^2 / 6, the third as above.
  Joint limits: |q| <= pi rad, |qdot| <= 8 rad/s;
  effort limits: 40 N m (shoulder), 20 N m (elbow). Static gravity torque at
  the shoulder is at most g (m1 r1 + m2 (l1 + r2)) = 10.4 N m.
  No damping, no friction: the paper's model (eq. 1) has none.
-->
<robot name="planar_2dof">
  <material name="grey"><color rgba="0.55 0.57 0.60 1.0"/></material>
  <material name="blue"><color rgba="0.20 0.40 0.80 1.0"/></material>
  <material name="orange"><color rgba="0.95 0.55 0.15 1.0"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.10"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159265" upper="3.14159265" velocity="8.0" effort="40.0"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.20 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.000833333333" ixy="0" ixz="0"
               iyy="0.027083333333" iyz="0" izz="0.027083333333"/>
    </inertial>
    <visual>
      <origin xyz="0.20 0 0" rpy="0 0 0"/>
      <geometry><box size="0.40 0.05 0.05"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0.20 0 0" rpy="0 0 0"/>
      <geometry><box size="0.40 0.05 0.05"/></geometry>
    </collision>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.40 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159265" upper="3.14159265" velocity="8.0" effort="20.0"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.0005" ixy="0" ixz="0"
               iyy="0.00925" iyz="0" izz="0.00925"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.30 0.05 0.05"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.30 0.05 0.05"/></geometry>
    </collision>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="link2"/>
    <child link="tool"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
