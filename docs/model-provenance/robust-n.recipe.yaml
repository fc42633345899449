# The recipe that made lander_hil/data/model_robust.pt in session 11 (a record, not a recipe to run
# as it is): the run folder's recipe.yaml as written, run as
#   lander-hil train --recipe p2ff.yaml --seed 3 --out runs/p2ff-s3
# init_from was the session-10 model_robust.pt (git a580c91: the session-6 network with the pad
# feedforward), which this run's export replaced; the value warm-up is there because a policy file
# has no critic.  Its stage "polish2ff" is recipes/lander.yaml's stage 5, "narrow", stage for stage
# (ranges, lead, reward, learning rate, steps, checkpoints).  docs/model-provenance/robust.md.
name: p2ff
description: 'session 11 experiment: polish2 spread + low-margin + lead, from model_robust.pt'
algo: ppo
seed: 1
envs: 2
init_from: /work/main/lander_hil/data/model_robust.pt
export: selected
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
  action_scale_m: 0.5
  policy_rate_hz: 25.0
  action_filter_tau_s: 0.15
reward:
  landing_precision_scale_m: 0.03
  failure_penalty: 500
  landed_bonus: 120
  landed_bonus_min: 20
hyperparameters:
  learning_rate: 0.0001
  gamma: 0.998
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  log_std_init: -1.6
selection:
  grid: robustness
  grid_seed: 13
  grid_trials: 5
  nominal_seed: 3
  nominal_trials: 100
  max_cell_precision_m: 0.05
  min_nominal_success: 0.99
  replace_margin: 0.1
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
    low_margin_fraction: 0.25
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
    landing_precision_scale_m: 0.02
- name: polish2ff
  steps: 200000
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
    low_margin_fraction: 0.25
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
    landing_precision_scale_m: 0.02
  hyperparameters:
    learning_rate: 5.0e-05
  select:
    checkpoints:
    - 100000
    - 200000
