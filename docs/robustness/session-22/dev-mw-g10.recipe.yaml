name: dev-mw-g10
description: 'Session 22 development (mw-g10): mw with the thrust input gain at 10
  instead of 30.'
algo: ppo
seed: 1
envs: 1
init_from: /work/main/lander_hil/data/model.pt
export: latest
checkpoint_every: 50000
eval_every: 100000
eval_episodes: 10
progress_every_s: 120
scenarios:
  spl: 1
  lmpl: 2
  cmpl: 2
  ctl: 1
randomisation:
  mass_spread: 0.35
  kf_spread: 0.1
  motor_tau_s:
  - 0.05
  - 0.2
  rotor_drag_factor:
  - 0.5
  - 3.0
  motor_asymmetry: 0.03
  battery_sag:
  - 0.0
  - 0.08
  mocap_noise_m:
  - 0.0002
  - 0.003
  mocap_latency_s:
  - 0.0
  - 0.03
  mocap_drop_probability:
  - 0.0
  - 0.05
  start_offset_m: 0.3
  start_manoeuvre_s:
  - 0.0
  - 0.6
env:
  observe_thrust: true
  action_scale_m: 0.5
  policy_rate_hz: 25.0
  action_filter_tau_s: 0.15
reward:
  landing_precision_scale_m: 0.03
  failure_penalty: 500
  landed_bonus: 120
  landed_bonus_min: 20
hyperparameters:
  thrust_input_gain: 10.0
  learning_rate: 0.0001
  gamma: 0.998
  n_steps: 2048
  batch_size: 256
  n_epochs: 5
  log_std_init: -1.6
stages:
- name: value-warmup
  steps: 30000
  freeze_actor: true
  hyperparameters:
    learning_rate: 0.0003
  randomisation:
    mass_spread: 0.12
    kf_spread: 0.05
    motor_tau_s:
    - 0.05
    - 0.12
    rotor_drag_factor:
    - 0.8
    - 1.25
    motor_asymmetry: 0.02
    battery_sag:
    - 0.0
    - 0.05
    mocap_noise_m:
    - 0.0002
    - 0.002
    mocap_latency_s:
    - 0.0
    - 0.02
    mocap_drop_probability:
    - 0.0
    - 0.02
    low_margin_fraction: 0.4
    low_margin_mass_factor:
    - 1.15
    - 1.35
    low_margin_kf_factor:
    - 0.9
    - 0.95
    low_margin_motor_tau_s:
    - 0.1
    - 0.15
  env:
    pad_feedforward_gain_s2: 0.45
    pad_feedforward_window_s: 0.4
  reward:
    landed_bonus: 200
    landing_precision_scale_m: 0.015
    time_cost_per_s: 10.0
    failure_penalty: 1000
    touchdown_speed_cost_per_mps: 0.0
    touchdown_speed_allow_mps: 0.3
    brake_cost_per_m: 4000.0
    brake_free_hover_fraction: 0.53
    brake_full_hover_fraction: 0.6
- name: mw-g10
  steps: 300000
  randomisation:
    mass_spread: 0.12
    kf_spread: 0.05
    motor_tau_s:
    - 0.05
    - 0.12
    rotor_drag_factor:
    - 0.8
    - 1.25
    motor_asymmetry: 0.02
    battery_sag:
    - 0.0
    - 0.05
    mocap_noise_m:
    - 0.0002
    - 0.002
    mocap_latency_s:
    - 0.0
    - 0.02
    mocap_drop_probability:
    - 0.0
    - 0.02
    low_margin_fraction: 0.4
    low_margin_mass_factor:
    - 1.15
    - 1.35
    low_margin_kf_factor:
    - 0.9
    - 0.95
    low_margin_motor_tau_s:
    - 0.1
    - 0.15
  env:
    pad_feedforward_gain_s2: 0.45
    pad_feedforward_window_s: 0.4
  reward:
    landed_bonus: 200
    landing_precision_scale_m: 0.015
    time_cost_per_s: 10.0
    failure_penalty: 1000
    touchdown_speed_cost_per_mps: 0.0
    touchdown_speed_allow_mps: 0.3
    brake_cost_per_m: 4000.0
    brake_free_hover_fraction: 0.53
    brake_full_hover_fraction: 0.6
  hyperparameters:
    learning_rate: 5.0e-05
