<?xml version="1.0"?>
<!--
  holonomic_base: the project's omnidirectional mobile base, a rigid body that
  moves in the floor plane.

  Load it with a planar root (Robot.from_urdf(..., root_joint="planar")): the
  root moves the body in the x-y plane of its base placement (the floor), with
  q_root = (x, y, cos theta, sin theta) and v_root = (v_x, v_y, omega_z) in the
  body frame. The root is fully actuated, as mecanum or omni wheels make a
  base: u_root = (f_x, f_y, tau_z), N and N m, in the body frame, unbounded
  (Pinocchio gives a root joint no effort limit). The floor carries the weight:
  the planar root has no vertical motion, so gravity does no work and G = 0.

  Parameters (SI units), one uniform solid box a x b x c:
    a = 0.60 m (x, forward), b = 0.40 m (y), c = 0.20 m (z)
    mass m = 20.0 kg, centre of mass 0.10 m above the floor (the box's centre)
    inertia about the centre of mass, I = m (d1^2 + d2^2) / 12:
      Ixx = 20 (0.16 + 0.04) / 12 = 0.333333333 kg m^2
      Iyy = 20 (0.36 + 0.04) / 12 = 0.666666667 kg m^2
      Izz = 20 (0.36 + 0.16) / 12 = 0.866666667 kg m^2
    Only m and Izz enter the planar dynamics: H = diag(m, m, Izz) at any pose
    (the centre of mass is on the root's vertical axis).
  Frames: base_link (on the floor, under the centre), top (the middle of the
  top face, z = 0.20 m), front (the middle of the front face, x = 0.30 m,
  z = 0.10 m): task-space edges hold these.
  No friction, no wheel slip: the paper's model (eq. 1) has none.
-->
<robot name="holonomic_base">
  <material name="grey"><color rgba="0.55 0.57 0.60 1.0"/></material>
  <material name="orange"><color rgba="0.95 0.55 0.15 1.0"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <mass value="20.0"/>
      <inertia ixx="0.333333333333" ixy="0" ixz="0"
               iyy="0.666666666667" iyz="0" izz="0.866666666667"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <geometry><box size="0.60 0.40 0.20"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <geometry><box size="0.60 0.40 0.20"/></geometry>
    </collision>
  </link>

  <joint name="top_joint" type="fixed">
    <parent link="base_link"/>
    <child link="top"/>
    <origin xyz="0 0 0.20" rpy="0 0 0"/>
  </joint>
  <link name="top"/>

  <joint name="front_joint" type="fixed">
    <parent link="base_link"/>
    <child link="front"/>
    <origin xyz="0.30 0 0.10" rpy="0 0 0"/>
  </joint>
  <link name="front">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.20 0.06"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
</robot>
