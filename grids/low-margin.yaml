# Low-thrust-margin grid: the corner of recipes/lander.yaml's ranges where the firmware's attitude
# loop has least to spare (heavier, weaker propellers, slower motors), each cell flown with more
# trials than the robustness grid's 5 because its failures are rare and a flip there is the hazard
# the issue opened on.  The recipe's last selection flies it (`focus_grid`) at its own seed:
# `lander-hil eval --grid grids/low-margin.yaml --controller policy --policy M.pt --trials 10 --seed S`.
name: low-margin
drone: cf2
scenarios: [spl, lmpl, cmpl, ctl]
trials: 10
seed: 19
variants:
  - name: heavy-weak-slow
    description: the issue's lab drone - 30 % heavier, 8 % weaker, 150 ms motors
    mass_factor: 1.3
    thrust_factor: 0.92
    motor_tau_s: 0.15
  - name: corner
    description: the ranges' hard corner with motors at 150 ms - 35 % heavier, 10 % weaker
    mass_factor: 1.35
    thrust_factor: 0.9
    motor_tau_s: 0.15
  - name: heavy-weak
    description: 35 % heavier, 10 % weaker, the model's motors
    mass_factor: 1.35
    thrust_factor: 0.9
  - name: heavy-slow
    description: 35 % heavier, 150 ms motors
    mass_factor: 1.35
    motor_tau_s: 0.15
  - name: weak-slow
    description: 10 % weaker, 150 ms motors (10 % weaker at 200 ms does not hover on the firmware's PID)
    thrust_factor: 0.9
    motor_tau_s: 0.15
  - name: slow-motors-200
    description: 200 ms motors
    motor_tau_s: 0.2
