# Complex Trajectory Landing (CTL): 3-D pad motion plus the impeller mounted in the pad.
name: ctl
description: Curved horizontal motion, a vertical oscillation, and the pad's impeller jet.
scenario: ctl
episode_s: 20
pad:
  path:
    kind: complex3d
    speed_mps: [0.2, 0.46]
    turn_rate_radps: [0.3, 0.9]
    direction_change_interval_s: [2.0, 5.0]
    vertical_amplitude_m: 0.10
    vertical_period_s: [3.0, 6.0]
wind:
  impeller:
    enabled: true
