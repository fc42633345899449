# From scratch, v3 (session 19, an experiment): docs/model-provenance/scratch-v2.recipe.yaml with one change.
# ppo-s6 is not its run's last weights: it is the checkpoint chosen among that run's 100 k-step
# checkpoints from 0.5 M on by the mean of the four nominal precisions (seed 3 x 100, the best four
# again at seed 5; docs/model-provenance/selection.md).  v1 and v2 copied the step it was taken at
# (1.6 M) but not the choice, and at training seed 1 their nominal-6 ended 2.5 mm behind ppo-s6 in
# SPL.  v3's nominal-6 makes the choice as a selection on the nominal drone alone (`grid: null`,
# seed 3 x 100, candidates 0.5-1.6 M every 100 k, its stage's own checkpoints only); the seed-5
# confirmation of the top four is left out (one rule, one seed, as every recipe selection).
# Everything else, the stage seeds included, is v2's.
# From scratch, v2 (session 18, an experiment): docs/model-provenance/scratch.recipe.yaml with one change.
# v1 handed nominal-6's whole state to the value warm-up (its critic, its action noise, log std
# about -2.0 to -2.2, and its reward statistics), where recipes/lander.yaml starts the warm-up from
# the policy file ppo-s6.pt: the actor alone, a new critic, log_std_init -1.6, a new reward
# normaliser.  v2's warm-up starts as that one does (`start_from_actor: true`).  Everything else,
# the stage seeds included, is v1's.
# From scratch (session 16, an experiment: not yet the shipped recipe).  The six nominal stages are session 2's
# chain of PPO runs that made ppo-s6 (docs/model-provenance/ppo-s1..s6.run.json: their step counts,
# rewards, gammas, learning rates and scenario draws; each stage goes on from the last one's latest
# weights, where ppo-s5's run handed on its best checkpoint and ppo-s6 was taken by hand at step 1.6 M
# of its run), on 2 env processes with 1024-step rollouts (= their 4 x 512); then recipes/lander.yaml's
# stages as they are at 06f4f5b (= 57f4463 but for comments), its value warm-up included (the critic meets the setpoint low-pass and
# the full spread with the actor held).
# The training recipe of the shipped policy's line (lander_hil/data/model.pt, the default, came from session-12
# runs of these stages chained by hand: docs/model-provenance/robust.md):
# `lander-hil train --recipe recipes/lander.yaml --out runs/lander-f`.
# Everything the run depends on is here; run.json of each stage, selection.json of each stage that
# selects, and the exported model.pt's metadata record what was used and chosen.  Rerun the same
# command to resume (a finished stage or selection is not redone).
name: lander-robust
description: >-
  Fine-tune the PPO policy ppo-s6 (the shipped default until session 13) over the spread of real
  Crazyflies, with a 0.15 s low-pass on its setpoint offset in the loop (model file format 2): the
  actor is initialised from
  lander_hil/data/model_ppo_s6.pt, the critic (not in a policy file) is warmed up with the actor held,
  then both train over the full domain randomisation, then the landing's precision is paid more,
  and the last two stages narrow the spread so that the nominal drone's precision comes back, a
  quarter of their episodes on heavy, weak, slow (low-thrust-margin) drones so that they are not
  forgotten, with the pad-acceleration feedforward in their loop (model file format 5); the
  precise, polish and narrow stages each choose their checkpoint on the selection seeds by the
  written rule below.  The last three stages put a price on time (the robust policy landed 0.2 s
  later than ppo-s6 and so met more LMPL reversals), then pay precision more, then go on and select
  (since session 15 all three fly 40 % low-margin drones and price a failure at 1000); each goes on
  from the last weights of the stage before (session 12 chose each
  one's 200 k weights on fresh seeds by a rule written first: docs/model-provenance/robust.md).  The
  last stage chooses the file it exports (since session 14): its checkpoints, its starting policy and
  the narrow stage's choice, flown on the selection seeds and on the low-thrust-margin grid.
algo: ppo
seed: 1
envs: 2                      # a shared 2-core machine; more envs = more steps/s where cores allow
init_from: null              # from scratch: the six nominal stages below make what ppo-s6 was
export: selected             # which checkpoint of the last stage becomes OUT/model.pt (best | latest | selected: its select: block's choice)
checkpoint_every: 50000
eval_every: 100000           # nominal drone, the recipe's scenarios, eval_episodes trials each
eval_episodes: 10
progress_every_s: 120
scenarios: {spl: 1, lmpl: 2, cmpl: 2, ctl: 1}   # draw weights: the moving pads are where policies fail
# Domain randomisation around the chosen drone (drones/cf2.yaml unless `drone:` names another),
# per episode, uniform in each range (policy/env.py EnvConfig documents each one).
randomisation:
  mass_spread: 0.35                  # +-35 % mass (markers, bigger batteries, light frames)
  kf_spread: 0.10                    # +-10 % rotor thrust (propeller wear, motor spread)
  motor_tau_s: [0.05, 0.20]          # motor time constants, spin-up and spin-down drawn apart (s)
  rotor_drag_factor: [0.5, 3.0]      # x the model's rotor drag
  motor_asymmetry: 0.03              # +-3 % thrust per motor
  battery_sag: [0.0, 0.08]           # thrust lost linearly over the 20 s episode
  mocap_noise_m: [0.0002, 0.003]     # position noise (m, 1 sigma)
  mocap_latency_s: [0.0, 0.03]       # mocap latency (s)
  mocap_drop_probability: [0.0, 0.05]
  start_offset_m: 0.3
  start_manoeuvre_s: [0.0, 0.6]
env:
  action_scale_m: 0.5
  policy_rate_hz: 25.0
  action_filter_tau_s: 0.15          # the setpoint offset's low-pass (s): heavy, slow drones are not shaken by 25 Hz steps
reward:                              # policy/reward.py RewardParams overrides (ppo-s6's constants)
  landing_precision_scale_m: 0.03
  failure_penalty: 500
  landed_bonus: 120
  landed_bonus_min: 20
hyperparameters:                     # policy/train.py default_hyperparameters overrides
  learning_rate: 0.0001
  gamma: 0.998
  n_steps: 1024                      # x envs = 2048 samples per rollout
  batch_size: 256
  n_epochs: 5
  log_std_init: -1.6                 # action std 0.2 (0.1 m setpoint noise): fine-tuning, not exploring afresh
# How a stage with a `select:` block picks the checkpoint the next stage starts from (and the last one
# the file to export), policy/selection.py: its checkpoints and the policy it started from are flown on
# the selection seeds - never the seeds results are reported on (grid 7 and 29, nominal 1) - with
# runtime assurance off.  Rule: (1) every variant that hovers landed in every grid trial, no flip, and
# the nominal drone in >= 99 % of each scenario's trials; (2) no hovering cell's mean precision above
# 0.05 m; (3) of those, the best mean nominal precision; a checkpoint replaces a starting policy that
# passes only if 10 % better.  None passing: the least bad, marked so in selection.json and the log.
selection:
  grid: robustness                   # grids/robustness.yaml: 13 drone variants x the four scenarios
  grid_seed: 13
  grid_trials: 5                     # 260 landings
  nominal_seed: 3
  nominal_trials: 100                # 400 landings: the LMPL tail is rare
  max_cell_precision_m: 0.05
  min_nominal_success: 0.99
  replace_margin: 0.10
  # every selection also flies the low-thrust-margin grid, 10 trials a cell at its own seed (since
  # session 14: at training seed 4 the narrow stage's choice passed the 5-trial grid and flipped the
  # corner drone 4 times in 240 low-margin landings, found only by the last selection)
  focus_grid: low-margin             # grids/low-margin.yaml: 6 low-thrust-margin drones x the four scenarios
  focus_grid_seed: 19
  focus_grid_trials: 10              # 240 landings more a candidate
stages:
  - name: nominal-1                # ppo-s1: from scratch, a flat landing bonus
    steps: 390000
    scenarios: {spl: 1, lmpl: 1, cmpl: 1, ctl: 1}
    randomisation:                   # ppo-s6's: the nominal drone +-10 % mass, +-5 % thrust, its own motors
      mass_spread: 0.10
      kf_spread: 0.05
      motor_tau_s: null
      rotor_drag_factor: [1.0, 1.0]
      motor_asymmetry: 0.0
      battery_sag: [0.0, 0.0]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      start_offset_m: 0.0
    env: {action_filter_tau_s: 0.0}   # no setpoint low-pass (ppo-s6 flew without one)
    reward: {landed_bonus: 50, landed_bonus_min: 50, landing_precision_scale_m: 0.05, failure_penalty: 100}
    hyperparameters: {learning_rate: 0.0003, gamma: 0.99, log_std_init: -1.0}
  - name: nominal-2                # ppo-s2: the bonus pays precision (exp, 0.05 m)
    steps: 350000
    scenarios: {spl: 1, lmpl: 1, cmpl: 1, ctl: 1}
    randomisation:                   # ppo-s6's: the nominal drone +-10 % mass, +-5 % thrust, its own motors
      mass_spread: 0.10
      kf_spread: 0.05
      motor_tau_s: null
      rotor_drag_factor: [1.0, 1.0]
      motor_asymmetry: 0.0
      battery_sag: [0.0, 0.0]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      start_offset_m: 0.0
    env: {action_filter_tau_s: 0.0}   # no setpoint low-pass (ppo-s6 flew without one)
    reward: {landed_bonus: 70, landed_bonus_min: 20, landing_precision_scale_m: 0.05, failure_penalty: 100}
    hyperparameters: {learning_rate: 0.0003, gamma: 0.99, log_std_init: -1.0}
  - name: nominal-3                # ppo-s3: a longer horizon, moving starts, a failure at 200
    steps: 670000
    scenarios: {spl: 1, lmpl: 1, cmpl: 1, ctl: 1}
    randomisation:                   # ppo-s6's: the nominal drone +-10 % mass, +-5 % thrust, its own motors
      mass_spread: 0.10
      kf_spread: 0.05
      motor_tau_s: null
      rotor_drag_factor: [1.0, 1.0]
      motor_asymmetry: 0.0
      battery_sag: [0.0, 0.0]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      start_offset_m: 0.3
    env: {action_filter_tau_s: 0.0}   # no setpoint low-pass (ppo-s6 flew without one)
    reward: {landed_bonus: 70, landed_bonus_min: 20, landing_precision_scale_m: 0.05, failure_penalty: 200}
    hyperparameters: {learning_rate: 0.0003, gamma: 0.995, log_std_init: -1.0}
  - name: nominal-4                # ppo-s4: precision paid at 0.03 m
    steps: 550000
    scenarios: {spl: 1, lmpl: 1, cmpl: 1, ctl: 1}
    randomisation:                   # ppo-s6's: the nominal drone +-10 % mass, +-5 % thrust, its own motors
      mass_spread: 0.10
      kf_spread: 0.05
      motor_tau_s: null
      rotor_drag_factor: [1.0, 1.0]
      motor_asymmetry: 0.0
      battery_sag: [0.0, 0.0]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      start_offset_m: 0.3
    env: {action_filter_tau_s: 0.0}   # no setpoint low-pass (ppo-s6 flew without one)
    reward: {landed_bonus: 70, landed_bonus_min: 20, landing_precision_scale_m: 0.03, failure_penalty: 200}
    hyperparameters: {learning_rate: 0.0003, gamma: 0.995, log_std_init: -1.0}
  - name: nominal-5                # ppo-s5: gamma 0.998, a failure at 500
    steps: 250000
    scenarios: {spl: 1, lmpl: 1, cmpl: 1, ctl: 1}
    randomisation:                   # ppo-s6's: the nominal drone +-10 % mass, +-5 % thrust, its own motors
      mass_spread: 0.10
      kf_spread: 0.05
      motor_tau_s: null
      rotor_drag_factor: [1.0, 1.0]
      motor_asymmetry: 0.0
      battery_sag: [0.0, 0.0]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      start_offset_m: 0.3
    env: {action_filter_tau_s: 0.0}   # no setpoint low-pass (ppo-s6 flew without one)
    reward: {landed_bonus: 70, landed_bonus_min: 20, landing_precision_scale_m: 0.03, failure_penalty: 500}
    hyperparameters: {learning_rate: 0.0003, gamma: 0.998, log_std_init: -1.0}
  - name: nominal-6                # ppo-s6: LMPL drawn twice as often, a bigger bonus, smaller steps
    steps: 1600000
    scenarios: {spl: 1, lmpl: 2, cmpl: 1, ctl: 1}
    randomisation:                   # ppo-s6's: the nominal drone +-10 % mass, +-5 % thrust, its own motors
      mass_spread: 0.10
      kf_spread: 0.05
      motor_tau_s: null
      rotor_drag_factor: [1.0, 1.0]
      motor_asymmetry: 0.0
      battery_sag: [0.0, 0.0]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      start_offset_m: 0.3
    env: {action_filter_tau_s: 0.0}   # no setpoint low-pass (ppo-s6 flew without one)
    reward: {landed_bonus: 120, landed_bonus_min: 20, landing_precision_scale_m: 0.03, failure_penalty: 500}
    hyperparameters: {learning_rate: 0.0001, gamma: 0.998, log_std_init: -1.0}
    select:                          # v3: ppo-s6's choice, by nominal precision on the nominal drone alone
      grid: null
      focus_grid: null
      include_start: false
      checkpoints: [500000, 600000, 700000, 800000, 900000, 1000000, 1100000, 1200000, 1300000, 1400000, 1500000, 1600000]
  - name: value-warmup               # the critic learns the shipped actor's returns; the actor is held
    steps: 30000
    freeze_actor: true
    start_from_actor: true           # v2: from nominal-6's actor alone, as recipes/lander.yaml starts from ppo-s6.pt
    hyperparameters: {learning_rate: 0.0003}
  - name: robust                     # actor and critic over the full randomisation
    steps: 1000000                   # robust by 200-600 k steps; nominal precision decays after (docs/robustness)
  - name: precise                    # the same spread, the landing's precision paid more, smaller steps
    steps: 400000
    reward: {landed_bonus: 200, landing_precision_scale_m: 0.02}
    hyperparameters: {learning_rate: 0.00005}
    select: {checkpoints: [100000, 200000, 300000, 400000]}   # and the robust stage's last weights (start)
  - name: polish                     # a narrower spread for the last steps: nominal precision comes back, the grid stays landed
    steps: 300000
    randomisation:                   # the stages before flew the full ranges above (the model file records the last stage's)
      mass_spread: 0.20
      kf_spread: 0.06
      motor_tau_s: [0.05, 0.15]
      rotor_drag_factor: [0.7, 1.5]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      # a quarter of the episodes fly a low-thrust-margin drone (heavy, weak propellers, slow motors):
      # drawn independently from the ranges above, a drone in this box is about 1 in 400 episodes
      # (and none is heavier than +20 %), yet it is the one the firmware's attitude loop has least to
      # spare on.  The box is the full ranges' hard corner, motors cut at 150 ms: at 35 % heavier and
      # 10 % weaker the firmware's PID itself stops hovering from 170 ms (the hover check).  Tried in
      # stage 3 as well: no seed more passed its rule (docs/robustness/robust-policy.md, session 8).
      low_margin_fraction: 0.25
      low_margin_mass_factor: [1.15, 1.35]
      low_margin_kf_factor: [0.90, 0.95]
      low_margin_motor_tau_s: [0.10, 0.15]
    # the setpoint leads a turning pad by 0.45 s^2 x its acceleration fitted over 0.4 s of poses
    # (core/feedforward.py; chosen on diagnostic seeds, docs/robustness/feedforward.md): in the loop
    # here, every selection candidate flies with it (the starting policy too), and the file carries it
    env: {pad_feedforward_gain_s2: 0.45, pad_feedforward_window_s: 0.4}
    reward: {landed_bonus: 200, landing_precision_scale_m: 0.02}
    hyperparameters: {learning_rate: 0.00005}
    select: {checkpoints: [100000, 200000, 300000]}           # and the precise stage's choice (start)
  - name: narrow                     # about ppo-s6's spread (slow motors kept), the low-margin quarter and the lead kept: SPL's precision comes back
    steps: 200000
    randomisation:                   # session 6's "polish2" ranges (alone it lost heavy-weak-slow's curves: 0.054-0.063 m), with the lead they hold
      mass_spread: 0.12
      kf_spread: 0.05
      motor_tau_s: [0.05, 0.12]
      rotor_drag_factor: [0.8, 1.25]
      motor_asymmetry: 0.02
      battery_sag: [0.0, 0.05]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      low_margin_fraction: 0.25
      low_margin_mass_factor: [1.15, 1.35]
      low_margin_kf_factor: [0.90, 0.95]
      low_margin_motor_tau_s: [0.10, 0.15]
    env: {pad_feedforward_gain_s2: 0.45, pad_feedforward_window_s: 0.4}
    reward: {landed_bonus: 200, landing_precision_scale_m: 0.02}
    hyperparameters: {learning_rate: 0.00005}
    select: {checkpoints: [100000, 200000]}                   # and the polish stage's choice (start)
  # Stages 6-8 since session 15: 40 % low-margin episodes in each (not only time-margin) and a flip
  # or crash priced at 1000 instead of 500 against the time saved - chosen on development seeds from
  # training seed 5's narrow choice over half the time cost (docs/robustness/session-15-rules.md)
  - name: time                       # the narrow stage with a price on time: lands ~0.35 s sooner, meets fewer LMPL reversals
    steps: 200000
    randomisation:                   # the narrow stage's, more low-margin episodes
      mass_spread: 0.12
      kf_spread: 0.05
      motor_tau_s: [0.05, 0.12]
      rotor_drag_factor: [0.8, 1.25]
      motor_asymmetry: 0.02
      battery_sag: [0.0, 0.05]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      low_margin_fraction: 0.4                 # since session 15 (time-margin's share in all three time stages)
      low_margin_mass_factor: [1.15, 1.35]
      low_margin_kf_factor: [0.90, 0.95]
      low_margin_motor_tau_s: [0.10, 0.15]
    env: {pad_feedforward_gain_s2: 0.45, pad_feedforward_window_s: 0.4}
    reward: {landed_bonus: 200, landing_precision_scale_m: 0.02, time_cost_per_s: 10.0, failure_penalty: 1000}   # policy/reward.py: 10 per second of flight
    hyperparameters: {learning_rate: 0.00005}
  - name: time-precise               # SPL's precision back: the landing bonus steeper
    steps: 200000
    randomisation:                   # the narrow stage's, more low-margin episodes
      mass_spread: 0.12
      kf_spread: 0.05
      motor_tau_s: [0.05, 0.12]
      rotor_drag_factor: [0.8, 1.25]
      motor_asymmetry: 0.02
      battery_sag: [0.0, 0.05]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      low_margin_fraction: 0.4                 # since session 15 (time-margin's share in all three time stages)
      low_margin_mass_factor: [1.15, 1.35]
      low_margin_kf_factor: [0.90, 0.95]
      low_margin_motor_tau_s: [0.10, 0.15]
    env: {pad_feedforward_gain_s2: 0.45, pad_feedforward_window_s: 0.4}
    reward: {landed_bonus: 200, landing_precision_scale_m: 0.015, time_cost_per_s: 10.0, failure_penalty: 1000}
    hyperparameters: {learning_rate: 0.00005}
  - name: time-margin                # 200 k more of time-precise's settings (until session 15 the only time stage with 40 %
                                     # low-margin episodes: a sooner landing lost the heavy, weak, slow drone once in ten)
    steps: 200000
    randomisation:                   # the narrow stage's, more low-margin episodes
      mass_spread: 0.12
      kf_spread: 0.05
      motor_tau_s: [0.05, 0.12]
      rotor_drag_factor: [0.8, 1.25]
      motor_asymmetry: 0.02
      battery_sag: [0.0, 0.05]
      mocap_noise_m: [0.0002, 0.002]
      mocap_latency_s: [0.0, 0.02]
      mocap_drop_probability: [0.0, 0.02]
      low_margin_fraction: 0.4
      low_margin_mass_factor: [1.15, 1.35]
      low_margin_kf_factor: [0.90, 0.95]
      low_margin_motor_tau_s: [0.10, 0.15]
    env: {pad_feedforward_gain_s2: 0.45, pad_feedforward_window_s: 0.4}
    reward: {landed_bonus: 200, landing_precision_scale_m: 0.015, time_cost_per_s: 10.0, failure_penalty: 1000}
    hyperparameters: {learning_rate: 0.00005}
    # the file that ships is chosen, not the last weights (session 13: the last weights of a second seed
    # flipped the heavy, weak, slow drone at a fresh seed after every selection before had passed on 5
    # trials a cell): the stage's checkpoints and its starting policy (the time-precise stage's last
    # weights) flown on the selection seeds and the low-margin grid like every selection
    select:
      checkpoints: [50000, 100000, 150000, 200000]
      fallback: [narrow]               # and the narrow stage's choice, flown the same way: a time stage that lost
                                       # a drone the narrow choice landed cannot ship (session 14, seed 2)
