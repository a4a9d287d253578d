<?xml version="1.0"?>
<robot name="finger_rl_index">
  <link name="base" />
  <link name="proximal">
    <inertial>
      <origin xyz="0.0287 0.0 0.0" rpy="0 0 0" />
      <mass value="0.0171" />
      <inertia ixx="1.2304607362785764e-06" ixy="0.0" ixz="0.0" iyy="2.743280688252414e-06" iyz="0.0" izz="3.33e-06" />
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="../meshes/proximal.stl" />
      </geometry>
      <material name="skin">
        <color rgba="0.93 0.76 0.64 1.0" />
      </material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="../meshes/proximal.stl" />
      </geometry>
    </collision>
  </link>
  <link name="medial">
    <inertial>
      <origin xyz="0.0178 0.0 0.0" rpy="0 0 0" />
      <mass value="0.0064" />
      <inertia ixx="3.341784536321127e-07" ixy="0.0" ixz="0.0" iyy="3.5069804611136163e-07" iyz="0.0" izz="4.36e-07" />
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="../meshes/medial.stl" />
      </geometry>
      <material name="skin">
        <color rgba="0.93 0.76 0.64 1.0" />
      </material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="../meshes/medial.stl" />
      </geometry>
    </collision>
  </link>
  <link name="distal">
    <inertial>
      <origin xyz="0.0134 0.0 0.0" rpy="0 0 0" />
      <mass value="0.0036" />
      <inertia ixx="9.275408856051196e-08" ixy="0.0" ixz="0.0" iyy="1.8517001663684187e-07" iyz="0.0" izz="1.44e-07" />
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="../meshes/distal.stl" />
      </geometry>
      <material name="skin">
        <color rgba="0.93 0.76 0.64 1.0" />
      </material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="../meshes/distal.stl" />
      </geometry>
    </collision>
  </link>
  <link name="fingertip" />
  <joint name="joint1" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0 0 0" />
    <parent link="base" />
    <child link="proximal" />
    <axis xyz="0 0 1" />
    <limit lower="1.5707963267948966" upper="3.141592653589793" effort="0.1" velocity="100.0" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <joint name="joint2" type="revolute">
    <origin xyz="0.0453 0.0 0.0" rpy="0 0 0" />
    <parent link="proximal" />
    <child link="medial" />
    <axis xyz="0 0 1" />
    <limit lower="0.0" upper="1.5707963267948966" effort="0.1" velocity="100.0" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <joint name="joint3" type="revolute">
    <origin xyz="0.0256 0.0 0.0" rpy="0 0 0" />
    <parent link="medial" />
    <child link="distal" />
    <axis xyz="0 0 1" />
    <limit lower="0.0" upper="1.5707963267948966" effort="0.1" velocity="100.0" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <joint name="fingertip_joint" type="fixed">
    <origin xyz="0.0245 0.0 0.0" rpy="0 0 0" />
    <parent link="distal" />
    <child link="fingertip" />
  </joint>
</robot>
