description: >
  Motion-capture flight with the onboard PID controller and the Kalman estimator, fed by extpose
  from the ground station (lander-hil fly). Position and velocity gains are the CF2.x firmware
  defaults; the quaternion std dev is the one Bitcraze's mocap examples use.
params:
  stabilizer.estimator: 2          # Kalman
  stabilizer.controller: 1         # PID
  commander.enHighLevel: 1         # deprecated in firmware 2026.x, still set by the examples
  locSrv.extPosStdDev: 0.01        # m, mocap position measurement std dev (firmware default)
  locSrv.extQuatStdDev: 0.008      # Bitcraze mocap examples
  posCtlPid.xKp: 2.0
  posCtlPid.yKp: 2.0
  posCtlPid.zKp: 2.0
  posCtlPid.zKi: 0.5
  velCtlPid.vxKp: 25.0
  velCtlPid.vyKp: 25.0
  velCtlPid.vzKp: 25.0
  posCtlPid.xVelMax: 1.0           # m/s
  posCtlPid.yVelMax: 1.0
  posCtlPid.zVelMax: 1.0
