# Identification flight for `lander-hil identify`: hover and steps in still air, well away from the
# pad and the floor, so the motor commands and the motion they cause are all that is in the log.
# `python -m lander_hil.identification.excite --drone D --out DIR` flies it in lockstep simulation
# (the same log format as a dry run); on a real drone, any flight with climbs, descents and
# sideways moves above 0.3 m serves (a landing flight does, with less excitation).
name: identify
description: hover and position steps (z, x, y) for system identification; no wind
scenario: custom
episode_s: 40.0
pad:
  size_m: 0.5
  start_xy_m: [0.0, 0.0]
  path: {kind: static}
drone:
  height_above_pad_m: [0.9, 0.9]
  horizontal_distance_m: [1.2, 1.2]
  yaw_rad: [0.0, 0.0]
  start_airborne: true
wind:
  episode_probability: 0.0
