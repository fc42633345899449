# A Crazyflie 2.1 as flown in a motion-capture lab (markers on, 31.9 g), from the system
# identification utiasDSL publishes with crazyflow: the package utiasDSL/drone-models, model
# cf2x_L250, file drone_models/data/params.toml@35982d3f (physical parameters and the
# first_principles model's rotor dynamics) and drone_models/so_rpy_rotor_drag/params.toml.
# Derived values say how they were derived (g = 9.8 m/s^2, this project's gravity).
schema_version: 1
name: cf21_mocap
description: >-
  Crazyflie 2.1 with L250 propellers, mocap markers and a 250 mAh battery (31.9 g), flight-
  identified by utiasDSL; the CF2.1 battery-compensated firmware build, whose motor command is a
  per-motor force (command / 65535 x 0.12 N).
mass_kg: 0.0319
inertia_kgm2: [16.8e-6, 16.8e-6, 29.8e-6]
arm_m: 0.046
prop_offset_m: 0.03253
prop_radius_m: 0.02355
thrust_map:
  kind: force_linear
  max_force_per_motor_n: 0.12
  full_force_min_v: 3.0
thrust_n_per_rpm2: 2.4582929831265485e-10
thrust_n_per_rpm: -5.382196214637237e-7
torque_nm_per_rpm2: 1.4592584373980652e-12
motor_time_constant:
  spin_up_s: 0.1360
  spin_down_s: 0.1079
rotor_drag:
  xy: 1.8533e-6
  z: 1.6088e-6
ground_effect_coeff: 11.36859
battery:
  capacity_mah: 250.0
sources:
  mass_kg: "utiasDSL/drone-models drone_models/data/params.toml@35982d3f [cf2x_L250] mass = 0.0319 (drones.py: 'Crazyflie 2.x with L250 propellers (31.9 g)'; 4.9 g over the bare 27 g airframe)"
  inertia_kgm2: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] J diagonal (marked TODO upstream: not flight-identified)"
  arm_m: "Crazyflie firmware ARM_LENGTH 0.046 m, platform_defaults_cf2.h (crazyflie-facts.md section 4.3); = prop_offset_m x sqrt(2)"
  prop_offset_m: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] L = 0.03253 (the x/y lever of each rotor in its mixing matrix)"
  prop_radius_m: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] prop_radius = 23.55e-3"
  thrust_map: "force per motor = command/65535 x THRUST_MAX 0.12 N in the battery-compensated CF2.1 build (platform_defaults_cf2.h, crazyflie-facts.md 4.3; drone-models params.toml thrust_max = 0.12); full force down to 3.0 V: drone-models vmotor2thrust cubic gives 0.1216 N at 3.0 V"
  thrust_n_per_rpm2: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] rpm2thrust[2]"
  thrust_n_per_rpm: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] rpm2thrust[1]"
  torque_nm_per_rpm2: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] rpm2torque[2] (its linear term 1.41e-9 N m/rpm, ~5 % at hover, is left out)"
  motor_time_constant: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] rotor_dyn_coef (first_principles model): spin-up 7.3556 1/s -> 0.1360 s; spin-down 2.4444e-4 (w_cmd^2 - w^2) 1/(rpm s), linearised at the hover speed 18 959 rpm -> 1/(2 x 2.4444e-4 x 18959) = 0.1079 s"
  rotor_drag: "utiasDSL/drone-models params.toml@35982d3f [cf2x_L250] drag_matrix (so_rpy_rotor_drag fit) -0.01471782 (x, y) and -0.01277641 (z) N/(m/s), divided by the summed hover rotor speed 7941 rad/s to this model's per-rad/s form"
  ground_effect_coeff: "not identified by drone-models; the gym-pybullet-drones cf2x.urdf@90b178ab gnd_eff_coeff"
  battery: "Bitcraze Crazyflie 2.1 stock battery (250 mAh 1S LiPo), the '250' flown in drone-models' L250 set-up"
