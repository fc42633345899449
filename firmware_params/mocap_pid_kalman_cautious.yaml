description: >
  As mocap_pid_kalman.yaml, with lower velocity and tilt limits for first flights in a small
  volume or near people: the PID saturates earlier, so a bad setpoint moves the drone slower.
params:
  stabilizer.estimator: 2
  stabilizer.controller: 1
  commander.enHighLevel: 1
  locSrv.extPosStdDev: 0.01
  locSrv.extQuatStdDev: 0.008
  posCtlPid.xVelMax: 0.5           # m/s
  posCtlPid.yVelMax: 0.5
  posCtlPid.zVelMax: 0.5
  posCtlPid.rLimit: 15.0           # deg
  posCtlPid.pLimit: 15.0
