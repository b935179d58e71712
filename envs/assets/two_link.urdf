<?xml version="1.0"?>
<!-- The RR arm of the paper's Sec. 5.1 (after Lynch and Park, Modern Robotics): links of 1 m and 0.5 m,
     each with its mass (2 kg, 1.5 kg) concentrated at its far end (a small sphere's inertia keeps the
     models regular). It moves in the vertical x-z plane: both joints turn about -y, so q = 0 points the
     arm along +x and positive angles lift it towards +z. Gravity is -z in MuJoCo and Pinocchio alike.
     The paper's hinges are unlimited; the +-pi range here only bounds the action space. Speed and
     torque limits are this project's choice: 2.5 rad/s, and 60 / 20 N m (the largest gravity torques
     are 28.2 and 7.4 N m). This one file is loaded by both MuJoCo and Pinocchio. -->
<robot name="two_link">
  <link name="base"/>
  <link name="link1">
    <inertial><origin xyz="1 0 0"/><mass value="2.0"/>
      <inertia ixx="0.002" iyy="0.002" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="link2">
    <inertial><origin xyz="0.5 0 0"/><mass value="1.5"/>
      <inertia ixx="0.0015" iyy="0.0015" izz="0.0015" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="tool"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/><child link="link1"/><axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="60" velocity="2.5"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/><origin xyz="1 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="20" velocity="2.5"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link2"/><child link="tool"/><origin xyz="0.5 0 0"/>
  </joint>
</robot>
