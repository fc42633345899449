<?xml version="1.0"?>
<!-- Crazyflie 2.x for lander-hil: the ONE source of the airframe constants.
     Values: crazyflie-facts.md section 5 (the published gym-pybullet-drones cf2x constants).
     <crazyflie> is a lander-hil tag that pybullet ignores; lander_hil/sim/crazyflie_model.py parses it.
       mass/inertia are read from <inertial> (kg, kg m^2).
       arm_m           torque lever arm (m), distance from the centre to each motor
       kf              thrust per motor = kf * rpm^2 (N)
       km              yaw (drag) torque per motor = km * rpm^2 (N m)
       thrust2weight   max total thrust / weight
       prop_radius_m   propeller radius (m), for ground effect
       drag_coeff_xy/z rotor drag: F_body = -coeff * sum(omega_i) * v_body, omega in rad/s
       gnd_eff_coeff   ground effect: extra thrust per prop = kf rpm^2 coeff (r / 4h)^2
       motor_tau_s     first-order motor time constant (s), see crazyflie_model.py
       pwm_to_rpm_a/b  rpm = a * pwm + b (pwm 0..65535), the mapping gym-pybullet-drones uses
       prop positions  prop_offset_m: |x| = |y| of each prop in the X configuration (m)
-->
<robot name="cf2x">
  <crazyflie arm_m="0.0397" kf="3.16e-10" km="7.94e-12" thrust2weight="2.25"
             prop_radius_m="2.31348e-2" drag_coeff_xy="9.1785e-7" drag_coeff_z="10.311e-7"
             gnd_eff_coeff="11.36859" prop_offset_m="0.028" motor_tau_s="0.072"
             pwm_to_rpm_a="0.2685" pwm_to_rpm_b="4070.3"/>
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
