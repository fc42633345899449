# Linear Moving Point Landing (LMPL): the pad moves on a line and reverses suddenly.
name: lmpl
description: Pad on a straight line at up to 0.46 m/s with sudden reversals every 2-5 s.
scenario: lmpl
episode_s: 20
pad:
  path:
    kind: linear
    speed_mps: [0.2, 0.46]
    direction_change_interval_s: [2.0, 5.0]
