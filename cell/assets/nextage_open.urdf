<?xml version="1.0"?>
<!-- Kawada NEXTAGE OPEN, authored by scripts/make_urdf.py from shared/nextage/kinematics.yaml.
     Collision geometry: boxes from the real meshes' bounds, also the coloured visuals; the hand is added
     from the cell file. -->
<robot name="NextageOpen">
  <material name="body"><color rgba="0.80 0.81 0.83 1"/></material>
  <material name="head"><color rgba="0.30 0.32 0.36 1"/></material>
  <material name="arm"><color rgba="0.93 0.93 0.92 1"/></material>
  <material name="wrist"><color rgba="0.45 0.47 0.52 1"/></material>
  <link name="WAIST">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1000"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.1829 0 -0.485" rpy="0 0 0"/>
      <geometry><box size="0.5874 0.5878 0.97"/></geometry>
      <material name="body"/>
    </visual>
    <collision>
      <origin xyz="-0.1829 0 -0.485" rpy="0 0 0"/>
      <geometry><box size="0.5874 0.5878 0.97"/></geometry>
    </collision>
    <visual>
      <origin xyz="-5e-05 0.0002 0.1148" rpy="0 0 0"/>
      <geometry><box size="0.1259 0.1256 0.2296"/></geometry>
      <material name="body"/>
    </visual>
    <collision>
      <origin xyz="-5e-05 0.0002 0.1148" rpy="0 0 0"/>
      <geometry><box size="0.1259 0.1256 0.2296"/></geometry>
    </collision>
  </link>
  <link name="CHEST_JOINT0_Link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.05095 0.00045 0.39175" rpy="0 0 0"/>
      <geometry><box size="0.2717 0.4443 0.3243"/></geometry>
      <material name="body"/>
    </visual>
    <collision>
      <origin xyz="-0.05095 0.00045 0.39175" rpy="0 0 0"/>
      <geometry><box size="0.2717 0.4443 0.3243"/></geometry>
    </collision>
  </link>
  <link name="HEAD_JOINT0_Link">
    <inertial>
      <origin xyz="-2.292e-05 0.00547848 -0.00784016" rpy="0 0 0"/>
      <mass value="0.317929"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.0125 0.007 -0.00225" rpy="0 0 0"/>
      <geometry><box size="0.083 0.072 0.0505"/></geometry>
      <material name="head"/>
    </visual>
    <collision>
      <origin xyz="-0.0125 0.007 -0.00225" rpy="0 0 0"/>
      <geometry><box size="0.083 0.072 0.0505"/></geometry>
    </collision>
  </link>
  <link name="HEAD_JOINT1_Link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0808593"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.03535 0 0.08395" rpy="0 0 0"/>
      <geometry><box size="0.2385 0.2182 0.2079"/></geometry>
      <material name="head"/>
    </visual>
    <collision>
      <origin xyz="-0.03535 0 0.08395" rpy="0 0 0"/>
      <geometry><box size="0.2385 0.2182 0.2079"/></geometry>
    </collision>
  </link>
  <link name="LARM_JOINT0_Link">
    <inertial>
      <origin xyz="-0.00226388 -0.00521383 0.0156081" rpy="0 0 0"/>
      <mass value="1.32626"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.00135 0.0074 0.0166" rpy="0 0 0"/>
      <geometry><box size="0.0867 0.0938 0.156"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.00135 0.0074 0.0166" rpy="0 0 0"/>
      <geometry><box size="0.0867 0.0938 0.156"/></geometry>
    </collision>
  </link>
  <link name="LARM_JOINT1_Link">
    <inertial>
      <origin xyz="-5.236e-05 0.0583134 -0.107061" rpy="0 0 0"/>
      <mass value="1.14898"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.02235 0.11475 -0.1245" rpy="0 0 0"/>
      <geometry><box size="0.1173 0.1495 0.321"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.02235 0.11475 -0.1245" rpy="0 0 0"/>
      <geometry><box size="0.1173 0.1495 0.321"/></geometry>
    </collision>
  </link>
  <link name="LARM_JOINT2_Link">
    <inertial>
      <origin xyz="-2.254e-05 0.00167107 -0.0715116" rpy="0 0 0"/>
      <mass value="0.577518"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.017 0.0214 -0.05915" rpy="0 0 0"/>
      <geometry><box size="0.1038 0.1248 0.1877"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.017 0.0214 -0.05915" rpy="0 0 0"/>
      <geometry><box size="0.1038 0.1248 0.1877"/></geometry>
    </collision>
  </link>
  <link name="LARM_JOINT3_Link">
    <inertial>
      <origin xyz="-1.788e-05 -0.00395812 -0.20273" rpy="0 0 0"/>
      <mass value="0.457418"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-5e-05 0.01325 -0.1991" rpy="0 0 0"/>
      <geometry><box size="0.0719 0.0995 0.1182"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-5e-05 0.01325 -0.1991" rpy="0 0 0"/>
      <geometry><box size="0.0719 0.0995 0.1182"/></geometry>
    </collision>
  </link>
  <link name="LARM_JOINT4_Link">
    <inertial>
      <origin xyz="0.00243131 0.00379733 -0.0577036" rpy="0 0 0"/>
      <mass value="0.418434"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.00375 0.0224 -0.0459" rpy="0 0 0"/>
      <geometry><box size="0.0745 0.0978 0.1406"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.00375 0.0224 -0.0459" rpy="0 0 0"/>
      <geometry><box size="0.0745 0.0978 0.1406"/></geometry>
    </collision>
  </link>
  <link name="LARM_JOINT5_Link">
    <inertial>
      <origin xyz="-0.048476 -3.2e-06 -0.0388988" rpy="0 0 0"/>
      <mass value="1.05156"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0.019 0 0" rpy="0 0 0"/>
      <geometry><box size="0.038 0.044 0.044"/></geometry>
      <material name="wrist"/>
    </visual>
    <collision>
      <origin xyz="0.019 0 0" rpy="0 0 0"/>
      <geometry><box size="0.038 0.044 0.044"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0325 0.0035 -0.032" rpy="0 0 0"/>
      <geometry><box size="0.065 0.067 0.124"/></geometry>
      <material name="wrist"/>
    </visual>
    <collision>
      <origin xyz="-0.0325 0.0035 -0.032" rpy="0 0 0"/>
      <geometry><box size="0.065 0.067 0.124"/></geometry>
    </collision>
  </link>
  <link name="RARM_JOINT0_Link">
    <inertial>
      <origin xyz="-0.00226388 0.00521383 0.0156081" rpy="0 0 0"/>
      <mass value="1.32626"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.00135 -0.0074 0.0166" rpy="0 0 0"/>
      <geometry><box size="0.0867 0.0938 0.156"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.00135 -0.0074 0.0166" rpy="0 0 0"/>
      <geometry><box size="0.0867 0.0938 0.156"/></geometry>
    </collision>
  </link>
  <link name="RARM_JOINT1_Link">
    <inertial>
      <origin xyz="-5.236e-05 -0.0583134 -0.107061" rpy="0 0 0"/>
      <mass value="1.14898"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.02235 -0.11475 -0.1245" rpy="0 0 0"/>
      <geometry><box size="0.1173 0.1495 0.321"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.02235 -0.11475 -0.1245" rpy="0 0 0"/>
      <geometry><box size="0.1173 0.1495 0.321"/></geometry>
    </collision>
  </link>
  <link name="RARM_JOINT2_Link">
    <inertial>
      <origin xyz="-2.254e-05 -0.00167107 -0.0715116" rpy="0 0 0"/>
      <mass value="0.577518"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.017 -0.0214 -0.05915" rpy="0 0 0"/>
      <geometry><box size="0.1038 0.1248 0.1877"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.017 -0.0214 -0.05915" rpy="0 0 0"/>
      <geometry><box size="0.1038 0.1248 0.1877"/></geometry>
    </collision>
  </link>
  <link name="RARM_JOINT3_Link">
    <inertial>
      <origin xyz="-1.788e-05 0.00395812 -0.20273" rpy="0 0 0"/>
      <mass value="0.457418"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-5e-05 -0.01325 -0.1991" rpy="0 0 0"/>
      <geometry><box size="0.0719 0.0995 0.1182"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-5e-05 -0.01325 -0.1991" rpy="0 0 0"/>
      <geometry><box size="0.0719 0.0995 0.1182"/></geometry>
    </collision>
  </link>
  <link name="RARM_JOINT4_Link">
    <inertial>
      <origin xyz="0.00243131 -0.00379733 -0.0577036" rpy="0 0 0"/>
      <mass value="0.418434"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="-0.00375 -0.0224 -0.0459" rpy="0 0 0"/>
      <geometry><box size="0.0745 0.0978 0.1406"/></geometry>
      <material name="arm"/>
    </visual>
    <collision>
      <origin xyz="-0.00375 -0.0224 -0.0459" rpy="0 0 0"/>
      <geometry><box size="0.0745 0.0978 0.1406"/></geometry>
    </collision>
  </link>
  <link name="RARM_JOINT5_Link">
    <inertial>
      <origin xyz="-0.048476 3.2e-06 -0.0388988" rpy="0 0 0"/>
      <mass value="1.05156"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0.019 0 0" rpy="0 0 0"/>
      <geometry><box size="0.038 0.044 0.044"/></geometry>
      <material name="wrist"/>
    </visual>
    <collision>
      <origin xyz="0.019 0 0" rpy="0 0 0"/>
      <geometry><box size="0.038 0.044 0.044"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0325 0.0035 -0.032" rpy="0 0 0"/>
      <geometry><box size="0.065 0.067 0.124"/></geometry>
      <material name="wrist"/>
    </visual>
    <collision>
      <origin xyz="-0.0325 0.0035 -0.032" rpy="0 0 0"/>
      <geometry><box size="0.065 0.067 0.124"/></geometry>
    </collision>
  </link>
  <joint name="CHEST_JOINT0" type="revolute">
    <parent link="WAIST"/>
    <child link="CHEST_JOINT0_Link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.84489" upper="2.84489" effort="100" velocity="1.91986"/>
  </joint>
  <joint name="HEAD_JOINT0" type="revolute">
    <parent link="CHEST_JOINT0_Link"/>
    <child link="HEAD_JOINT0_Link"/>
    <origin xyz="0 0 0.5695" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.22173" upper="1.22173" effort="100" velocity="2.61799"/>
  </joint>
  <joint name="HEAD_JOINT1" type="revolute">
    <parent link="HEAD_JOINT0_Link"/>
    <child link="HEAD_JOINT1_Link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.349066" upper="1.22173" effort="100" velocity="4.36332"/>
  </joint>
  <joint name="RARM_JOINT0" type="revolute">
    <parent link="CHEST_JOINT0_Link"/>
    <child link="RARM_JOINT0_Link"/>
    <origin xyz="0 -0.145 0.370296" rpy="0.261799 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.53589" upper="1.53589" effort="150" velocity="3.00197"/>
  </joint>
  <joint name="RARM_JOINT1" type="revolute">
    <parent link="RARM_JOINT0_Link"/>
    <child link="RARM_JOINT1_Link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.44346" upper="1.0472" effort="200" velocity="2.32129"/>
  </joint>
  <joint name="RARM_JOINT2" type="revolute">
    <parent link="RARM_JOINT1_Link"/>
    <child link="RARM_JOINT2_Link"/>
    <origin xyz="0 -0.095 -0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.75762" upper="0" effort="100" velocity="3.75246"/>
  </joint>
  <joint name="RARM_JOINT3" type="revolute">
    <parent link="RARM_JOINT2_Link"/>
    <child link="RARM_JOINT3_Link"/>
    <origin xyz="-0.03 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.87979" upper="1.8326" effort="100" velocity="4.60767"/>
  </joint>
  <joint name="RARM_JOINT4" type="revolute">
    <parent link="RARM_JOINT3_Link"/>
    <child link="RARM_JOINT4_Link"/>
    <origin xyz="0 0 -0.235" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.74533" upper="1.74533" effort="100" velocity="3.90954"/>
  </joint>
  <joint name="RARM_JOINT5" type="revolute">
    <parent link="RARM_JOINT4_Link"/>
    <child link="RARM_JOINT5_Link"/>
    <origin xyz="-0.047 0 -0.09" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.84489" upper="2.84489" effort="100" velocity="5.23599"/>
  </joint>
  <joint name="LARM_JOINT0" type="revolute">
    <parent link="CHEST_JOINT0_Link"/>
    <child link="LARM_JOINT0_Link"/>
    <origin xyz="0 0.145 0.370296" rpy="-0.261799 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.53589" upper="1.53589" effort="150" velocity="3.00197"/>
  </joint>
  <joint name="LARM_JOINT1" type="revolute">
    <parent link="LARM_JOINT0_Link"/>
    <child link="LARM_JOINT1_Link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.44346" upper="1.0472" effort="200" velocity="2.32129"/>
  </joint>
  <joint name="LARM_JOINT2" type="revolute">
    <parent link="LARM_JOINT1_Link"/>
    <child link="LARM_JOINT2_Link"/>
    <origin xyz="0 0.095 -0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.75762" upper="0" effort="100" velocity="3.9968"/>
  </joint>
  <joint name="LARM_JOINT3" type="revolute">
    <parent link="LARM_JOINT2_Link"/>
    <child link="LARM_JOINT3_Link"/>
    <origin xyz="-0.03 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.8326" upper="2.87979" effort="100" velocity="4.60767"/>
  </joint>
  <joint name="LARM_JOINT4" type="revolute">
    <parent link="LARM_JOINT3_Link"/>
    <child link="LARM_JOINT4_Link"/>
    <origin xyz="0 0 -0.235" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.74533" upper="1.74533" effort="100" velocity="3.90954"/>
  </joint>
  <joint name="LARM_JOINT5" type="revolute">
    <parent link="LARM_JOINT4_Link"/>
    <child link="LARM_JOINT5_Link"/>
    <origin xyz="-0.047 0 -0.09" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.84489" upper="2.84489" effort="100" velocity="5.23599"/>
  </joint>
</robot>
