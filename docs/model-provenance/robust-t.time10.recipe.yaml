# session 12: the recipe this run of the chain was trained by, as written (run files robust-t.*; docs/model-provenance/robust.md)
algo: ppo
checkpoint_every: 50000
description: 'session 12: narrow stage + time cost 10/s, from the session-11 model_robust.pt'
env:
  action_filter_tau_s: 0.15
  action_scale_m: 0.5
  policy_rate_hz: 25.0
envs: 2
eval_episodes: 10
eval_every: 100000
export: selected
hyperparameters:
  batch_size: 256
  gamma: 0.998
  learning_rate: 0.0001
  log_std_init: -1.6
  n_epochs: 5
  n_steps: 1024
init_from: /work/runs/d11/candidate.pt
name: time10
progress_every_s: 120
randomisation:
  battery_sag:
  - 0.0
  - 0.08
  kf_spread: 0.1
  mass_spread: 0.35
  mocap_drop_probability:
  - 0.0
  - 0.05
  mocap_latency_s:
  - 0.0
  - 0.03
  mocap_noise_m:
  - 0.0002
  - 0.003
  motor_asymmetry: 0.03
  motor_tau_s:
  - 0.05
  - 0.2
  rotor_drag_factor:
  - 0.5
  - 3.0
  start_manoeuvre_s:
  - 0.0
  - 0.6
  start_offset_m: 0.3
reward:
  failure_penalty: 500
  landed_bonus: 120
  landed_bonus_min: 20
  landing_precision_scale_m: 0.03
scenarios:
  cmpl: 2
  ctl: 1
  lmpl: 2
  spl: 1
seed: 1
selection:
  grid: robustness
  grid_seed: 13
  grid_trials: 5
  max_cell_precision_m: 0.05
  min_nominal_success: 0.99
  nominal_seed: 3
  nominal_trials: 100
  replace_margin: 0.1
stages:
- env:
    pad_feedforward_gain_s2: 0.45
    pad_feedforward_window_s: 0.4
  freeze_actor: true
  hyperparameters:
    learning_rate: 0.0003
  name: value-warmup
  randomisation:
    battery_sag:
    - 0.0
    - 0.05
    kf_spread: 0.05
    low_margin_fraction: 0.25
    low_margin_kf_factor:
    - 0.9
    - 0.95
    low_margin_mass_factor:
    - 1.15
    - 1.35
    low_margin_motor_tau_s:
    - 0.1
    - 0.15
    mass_spread: 0.12
    mocap_drop_probability:
    - 0.0
    - 0.02
    mocap_latency_s:
    - 0.0
    - 0.02
    mocap_noise_m:
    - 0.0002
    - 0.002
    motor_asymmetry: 0.02
    motor_tau_s:
    - 0.05
    - 0.12
    rotor_drag_factor:
    - 0.8
    - 1.25
  reward:
    landed_bonus: 200
    landing_precision_scale_m: 0.02
    time_cost_per_s: 10.0
  steps: 30000
- env:
    pad_feedforward_gain_s2: 0.45
    pad_feedforward_window_s: 0.4
  hyperparameters:
    learning_rate: 5.0e-05
  name: time
  randomisation:
    battery_sag:
    - 0.0
    - 0.05
    kf_spread: 0.05
    low_margin_fraction: 0.25
    low_margin_kf_factor:
    - 0.9
    - 0.95
    low_margin_mass_factor:
    - 1.15
    - 1.35
    low_margin_motor_tau_s:
    - 0.1
    - 0.15
    mass_spread: 0.12
    mocap_drop_probability:
    - 0.0
    - 0.02
    mocap_latency_s:
    - 0.0
    - 0.02
    mocap_noise_m:
    - 0.0002
    - 0.002
    motor_asymmetry: 0.02
    motor_tau_s:
    - 0.05
    - 0.12
    rotor_drag_factor:
    - 0.8
    - 1.25
  reward:
    landed_bonus: 200
    landing_precision_scale_m: 0.02
    time_cost_per_s: 10.0
  select:
    checkpoints:
    - 100000
    - 200000
  steps: 200000
