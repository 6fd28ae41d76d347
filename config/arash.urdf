<?xml version="1.0"?>
<!-- GENERATED from config/mechanism.yaml by `python -m arash_dynamics.urdf`: do not edit by hand.
     Parameter set: cad (nominal, from the CAD model).
     world and base_link are z-up; arash_base is the paper's base frame XYZ (X up), base_link_to_arash_base = Ry(-pi/2).
     The parallelogram loops are opened: coupler_a/coupler_b turn by -psi (mimic joints).
     All pivots sit on the phi axis at the RCM (axial offsets drop out of the dynamics).
     Visuals: simple shapes from the spec's lengths and the centres of mass; no mass. -->
<robot name="arash_asist">
  <material name="frame_grey"><color rgba="0.55 0.57 0.6 1.0"/></material>
  <material name="link_blue"><color rgba="0.2 0.4 0.75 1.0"/></material>
  <material name="coupler_orange"><color rgba="0.9 0.55 0.15 1.0"/></material>
  <material name="weight_dark"><color rgba="0.25 0.25 0.28 1.0"/></material>
  <material name="instrument_steel"><color rgba="0.85 0.85 0.88 1.0"/></material>
  <material name="rcm_red"><color rgba="0.85 0.1 0.1 1.0"/></material>
  <link name="world"/>
  <link name="base_link"/>
  <link name="arash_base">
    <visual>
      <origin xyz="-0.005 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.01 0.16 0.16"/></geometry>
      <material name="frame_grey"/>
    </visual>
  </link>
  <link name="mechanism_base">
    <visual>
      <origin xyz="0.0 0.0 0.003" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.02" length="0.006"/></geometry>
      <material name="frame_grey"/>
    </visual>
  </link>
  <link name="yoke">
    <inertial>
      <origin xyz="-0.00043869877 0.0 0.1069991" rpy="0 0 0"/>
      <mass value="0.26543241"/>
      <inertia ixx="0.00013368658" ixy="1.2784493e-07" ixz="-0.00012611901" iyy="0.00117659" iyz="7.4614746e-09" izz="0.0011491634"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.119" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.004" length="0.22599999999999998"/></geometry>
      <material name="frame_grey"/>
    </visual>
  </link>
  <link name="rcm">
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.003"/></geometry>
      <material name="rcm_red"/>
    </visual>
  </link>
  <link name="parallelogram_link">
    <inertial>
      <origin xyz="0.019065226 0.0 -0.013909607" rpy="0 0 0"/>
      <mass value="0.03108984"/>
      <inertia ixx="1.5868697e-05" ixy="-0.0" ixz="9.0687898e-06" iyy="3.388e-05" iyz="-0.0" izz="1.8441303e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.035 0.0 0.0" rpy="0.0 -0.0 0.0"/>
      <geometry><box size="0.07 0.008 0.008"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <link name="counterweight_arm">
    <inertial>
      <origin xyz="-0.0393 0.0 0.0" rpy="0 0 0"/>
      <mass value="0.73163251"/>
      <inertia ixx="0.00078532905" ixy="-2.7852846e-07" ixz="1.9563811e-05" iyy="0.00021881" iyz="-4.6793288e-09" izz="0.00078669095"/>
    </inertial>
    <visual>
      <origin xyz="-0.0393 0.0 0.0" rpy="0.0 -3.141592653589793 0.0"/>
      <geometry><box size="0.0786 0.008 0.008"/></geometry>
      <material name="weight_dark"/>
    </visual>
    <visual>
      <origin xyz="-0.0786 0.0 0.0" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.018" length="0.03"/></geometry>
      <material name="weight_dark"/>
    </visual>
  </link>
  <link name="parallelogram_link_2">
    <inertial>
      <origin xyz="0.047438312 0.0 0.0049896401" rpy="0 0 0"/>
      <mass value="0.03049235"/>
      <inertia ixx="2.4802024e-05" ixy="-0.0" ixz="1.4997048e-05" iyy="3.369e-05" iyz="-0.0" izz="1.3797976e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.046490678 0.0 0.009641954" rpy="0.0 -0.20449632882282504 0.0"/>
      <geometry><box size="0.09496000037569081 0.008 0.008"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <link name="tool_holder">
    <inertial>
      <origin xyz="0.010419288 0.0 -0.011475558" rpy="0 0 0"/>
      <mass value="0.1729787"/>
      <inertia ixx="0.00013145415" ixy="-8.2434719e-07" ixz="8.7520656e-05" iyy="0.00025152" iyz="-4.1853502e-08" izz="0.00014287585"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.8726646259971648 0.0"/>
      <geometry><box size="0.016 0.016 0.04"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <link name="coupler_a">
    <inertial>
      <origin xyz="0.0021651127 0.0 0.081071094" rpy="0 0 0"/>
      <mass value="0.03682429"/>
      <inertia ixx="1.0965377e-05" ixy="-0.0" ixz="-9.1110086e-06" iyy="8.556e-05" iyz="-0.0" izz="9.3834623e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.081071094" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.008 0.008 0.162142188"/></geometry>
      <material name="coupler_orange"/>
    </visual>
  </link>
  <link name="coupler_b">
    <inertial>
      <origin xyz="0.0021207215 0.0 0.052857474" rpy="0 0 0"/>
      <mass value="0.02445166"/>
      <inertia ixx="8.7285456e-06" ixy="-0.0" ixz="-3.6261833e-06" iyy="3.252e-05" iyz="-0.0" izz="3.9941454e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.052857474" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.008 0.008 0.105714948"/></geometry>
      <material name="coupler_orange"/>
    </visual>
  </link>
  <link name="insertion_carriage">
    <inertial>
      <origin xyz="-0.02728683 0.0 0.035783081" rpy="0 0 0"/>
      <mass value="0.06922699"/>
      <inertia ixx="5.0630849e-05" ixy="1.4797611e-08" ixz="-1.6999753e-05" iyy="6.194e-05" iyz="1.676397e-08" izz="1.5999151e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.8726646259971648 0.0"/>
      <geometry><box size="0.02 0.012 0.03"/></geometry>
      <material name="link_blue"/>
    </visual>
    <visual>
      <origin xyz="-0.08225671108990365 0.0 -0.01028460175498463" rpy="0.0 0.8726646259971648 0.0"/>
      <geometry><cylinder radius="0.00045" length="0.032"/></geometry>
      <material name="instrument_steel"/>
    </visual>
    <visual>
      <origin xyz="-0.1328156443357562 0.0 -0.05270858399429623" rpy="0.0 0.8726646259971648 0.0"/>
      <geometry><cylinder radius="0.006" length="0.1"/></geometry>
      <material name="instrument_steel"/>
    </visual>
  </link>
  <link name="instrument_tip"/>
  <joint name="world_to_base_link" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="base_link_to_arash_base" type="fixed">
    <parent link="base_link"/>
    <child link="arash_base"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -1.5707963267948966 0.0"/>
  </joint>
  <joint name="base_to_mechanism" type="fixed">
    <parent link="arash_base"/>
    <child link="mechanism_base"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.7330382858376184 0.0"/>
  </joint>
  <joint name="phi" type="revolute">
    <parent link="mechanism_base"/>
    <child link="yoke"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-0.7853981633974483" upper="0.7853981633974483" effort="0.5" velocity="3.490658503988659"/>
  </joint>
  <joint name="yoke_to_rcm" type="fixed">
    <parent link="yoke"/>
    <child link="rcm"/>
    <origin xyz="0.0 0.0 0.347" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="psi" type="revolute">
    <parent link="yoke"/>
    <child link="parallelogram_link"/>
    <origin xyz="0.0 0.0 0.347" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-0.5235987755982988" upper="1.0471975511965976" effort="0.5" velocity="3.490658503988659"/>
  </joint>
  <joint name="counterweight_fixed" type="fixed">
    <parent link="parallelogram_link"/>
    <child link="counterweight_arm"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.34906585 0.0"/>
  </joint>
  <joint name="parallelogram_link_2_fixed" type="fixed">
    <parent link="parallelogram_link"/>
    <child link="parallelogram_link_2"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="tool_holder_fixed" type="fixed">
    <parent link="parallelogram_link"/>
    <child link="tool_holder"/>
    <origin xyz="0.07 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="coupler_a_joint" type="revolute">
    <parent link="parallelogram_link"/>
    <child link="coupler_a"/>
    <origin xyz="0.07 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-1.0471975511965976" upper="0.5235987755982988" effort="0.5" velocity="3.490658503988659"/>
    <mimic joint="psi" multiplier="-1" offset="0"/>
  </joint>
  <joint name="coupler_b_joint" type="revolute">
    <parent link="parallelogram_link"/>
    <child link="coupler_b"/>
    <origin xyz="0.092981356 0.0 0.019283908" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-1.0471975511965976" upper="0.5235987755982988" effort="0.5" velocity="3.490658503988659"/>
    <mimic joint="psi" multiplier="-1" offset="0"/>
  </joint>
  <joint name="d" type="prismatic">
    <parent link="tool_holder"/>
    <child link="insertion_carriage"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.766044443118978 0.0 0.6427876096865394"/>
    <limit lower="-0.027" upper="0.016" effort="5.0" velocity="0.1"/>
  </joint>
  <joint name="tip_fixed" type="fixed">
    <parent link="insertion_carriage"/>
    <child link="instrument_tip"/>
    <origin xyz="-0.07 0.0 0.0" rpy="0.0 0.8726646259971648 0.0"/>
  </joint>
</robot>
