<?xml version="1.0"?>
<!-- Crazyflie 2.x collision and visual geometry for lander-hil's pybullet world.
     The physics constants are NOT here: they live in drones/*.yaml (lander_hil/config/drone.py);
     the world sets the body's mass and inertia from the chosen drone model after loading this
     file, and the rotor model reads the rest.  The <inertial> below is pybullet's placeholder
     (the cf2 values, so the file alone still loads as a sensible body). -->
<robot name="cf2x">
  <link name="base_link">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.027"/>
      <inertia ixx="1.4e-5" ixy="0.0" ixz="0.0" iyy="1.4e-5" iyz="0.0" izz="2.17e-5"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><box size="0.09 0.09 0.02"/></geometry>
      <material name="blue"><color rgba="0.1 0.2 0.9 1"/></material>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.025"/></geometry>
    </collision>
  </link>
</robot>
