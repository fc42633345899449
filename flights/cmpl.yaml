# Curved Moving Point Landing (CMPL): the pad follows curves whose turn rate shifts.
name: cmpl
description: Pad on a curved path at up to 0.46 m/s; the turn rate and its sign change every 2-5 s.
scenario: cmpl
episode_s: 20
pad:
  path:
    kind: curved
    speed_mps: [0.2, 0.46]
    turn_rate_radps: [0.3, 0.9]
    direction_change_interval_s: [2.0, 5.0]
