<?xml version="1.0"?>
<!--
  free_flyer: the project's fully actuated free-flying body (a space robot's
  hull, a thruster-driven drone), one rigid body that moves in SE(3).

  Load it with a free-flyer root (Robot.from_urdf(..., root_joint="free_flyer")):
  q_root = (x, y, z, q_x, q_y, q_z, q_w), its pose in the base placement (a unit
  quaternion), and v_root = (v, omega), its twist in the body frame. The root is
  fully actuated, six thrusters' worth: u_root = (f, tau), N and N m, in the
  body frame, unbounded (Pinocchio gives a root joint no effort limit).
  Gravity (world -z) acts on it: G(q) is its weight in the body frame, which
  the laws compensate as they do an arm's.

  Parameters (SI units), one uniform solid box a x b x c, centre of mass at the
  body frame's origin:
    a = 0.40 m (x, forward), b = 0.30 m (y), c = 0.20 m (z)
    mass m = 6.0 kg
    inertia about the centre of mass, I = m (d1^2 + d2^2) / 12:
      Ixx = 6 (0.09 + 0.04) / 12 = 0.065 kg m^2
      Iyy = 6 (0.16 + 0.04) / 12 = 0.100 kg m^2
      Izz = 6 (0.16 + 0.09) / 12 = 0.125 kg m^2
    H = diag(m, m, m, Ixx, Iyy, Izz) in the body frame, at any pose.
  Frames: body (the centre), nose (the middle of the front face, x = 0.20 m):
  task-space edges hold these.
-->
<robot name="free_flyer">
  <material name="white"><color rgba="0.85 0.86 0.88 1.0"/></material>
  <material name="blue"><color rgba="0.20 0.40 0.80 1.0"/></material>

  <link name="body">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="6.0"/>
      <inertia ixx="0.065" ixy="0" ixz="0" iyy="0.100" iyz="0" izz="0.125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.40 0.30 0.20"/></geometry>
      <material name="white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.40 0.30 0.20"/></geometry>
    </collision>
  </link>

  <joint name="nose_joint" type="fixed">
    <parent link="body"/>
    <child link="nose"/>
    <origin xyz="0.20 0 0" rpy="0 0 0"/>
  </joint>
  <link name="nose">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.10 0.10"/></geometry>
      <material name="blue"/>
    </visual>
  </link>
</robot>
