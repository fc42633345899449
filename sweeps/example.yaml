# An example training sweep: `lander-hil sweep sweeps/example.yaml --ray auto`
# Every trial is one `lander-hil train` run (its own run folder under <out>/trials/tNNN), ranked at
# the end by the training gate: mean success over the scenarios, then mean precision.
# Settings are named as in `lander-hil train`: steps, envs, seed, checkpoint_every, eval_every,
# eval_episodes; hyper.NAME (the algorithm's hyperparameters), reward.NAME (policy/reward.py
# RewardParams), env.NAME (policy/env.py EnvConfig: scenarios and randomisation ranges).
name: example
algo: ppo
cpus_per_trial: 4            # Ray reserves this many CPUs per trial (default: envs)
base:                        # shared by every trial
  steps: 500000
  envs: 4
  checkpoint_every: 100000
  eval_every: 100000
  eval_episodes: 20          # per scenario, at every evaluation
  hyper:
    learning_rate: 3.0e-4
  env:
    scenarios: [spl, lmpl, cmpl, ctl]
grid:                        # every combination: 2 x 2 x 2 = 8 trials
  seed: [1, 2]
  hyper.learning_rate: [3.0e-4, 1.0e-4]
  reward.landed_bonus: [70, 120]
trials:                      # and these, each on top of base
  - {seed: 1, env.mass_spread: 0.2, env.kf_spread: 0.1}                     # wider airframe randomisation
  - {seed: 1, env.mocap_latency_s: [0.0, 0.04], env.mocap_noise_m: [0.0005, 0.004]}   # a worse mocap
