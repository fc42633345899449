# The published Crazyflie 2.x constants this project has always simulated (the default drone).
# Changing a value here changes every table in README.md: the eval numbers there were measured on
# exactly these values.
schema_version: 1
name: cf2
description: >-
  Bare Crazyflie 2.x (27 g, no markers) with the gym-pybullet-drones cf2x constants, driven
  through the CF2.0 PWM -> rpm -> kf rpm^2 map without battery compensation.
mass_kg: 0.027
inertia_kgm2: [1.4e-5, 1.4e-5, 2.17e-5]
arm_m: 0.0397
prop_offset_m: 0.028
prop_radius_m: 0.0231348
thrust_map:
  kind: pwm_rpm_quadratic
  pwm_to_rpm: [0.2685, 4070.3]
  voltage_reference_v: null
thrust_n_per_rpm2: 3.16e-10
thrust_n_per_rpm: 0.0
torque_nm_per_rpm2: 7.94e-12
motor_time_constant:
  spin_up_s: 0.072
  spin_down_s: 0.072
rotor_drag:
  xy: 9.1785e-7
  z: 10.311e-7
ground_effect_coeff: 11.36859
battery:
  capacity_mah: 250.0
sources:
  mass_kg: "utiasDSL/gym-pybullet-drones gym_pybullet_drones/assets/cf2x.urdf@90b178ab (base_link mass); ../shared/reference/crazyflie-facts.md section 5"
  inertia_kgm2: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (ixx, iyy, izz)"
  arm_m: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (arm)"
  prop_offset_m: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (prop link positions +-0.028 m)"
  prop_radius_m: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (prop_radius)"
  thrust_map: "rpm = 0.2685 pwm + 4070.3: J. Foerster, System Identification of the Crazyflie 2.0 Nano Quadrocopter, ETH Zurich 2015, as used by gym-pybullet-drones; no battery dependence (as simulated so far)"
  thrust_n_per_rpm2: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (kf)"
  thrust_n_per_rpm: "none in the cf2x model (pure kf rpm^2)"
  torque_nm_per_rpm2: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (km)"
  motor_time_constant: "72 ms both ways: the identified time constant cited in utiasDSL/gym-pybullet-drones PR #219 (crazyflie-facts.md section 3 item 11)"
  rotor_drag: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (drag_coeff_xy, drag_coeff_z; Foerster 2015's identified values)"
  ground_effect_coeff: "utiasDSL/gym-pybullet-drones cf2x.urdf@90b178ab (gnd_eff_coeff)"
  battery: "Bitcraze Crazyflie 2.1 stock battery: 250 mAh 1S LiPo"
