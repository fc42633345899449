# Robustness grid: `lander-hil eval --grid grids/robustness.yaml --controller policy --policy M.pt`.
# Drone variants around drones/cf2.yaml (the randomisation ranges of recipes/lander.yaml, their
# corners, and beyond them), each flown on the same seeds in every scenario.
name: robustness
drone: cf2
scenarios: [spl, lmpl, cmpl, ctl]
trials: 10
seed: 7
variants:
  - name: nominal
    description: drones/cf2.yaml as it is
  - name: light
    description: 35 % lighter (a bare frame)
    mass_factor: 0.65
  - name: heavy
    description: 35 % heavier (markers, a bigger battery)
    mass_factor: 1.35
  - name: weak
    description: 10 % less thrust (worn propellers)
    thrust_factor: 0.9
  - name: fast-motors
    description: 50 ms motor time constant
    motor_tau_s: 0.05
  - name: slow-motors-150
    description: 150 ms motors (flight identifications report about twice the simulator's 72 ms)
    motor_tau_s: 0.15
  - name: slow-motors-200
    description: 200 ms motors, the top of the range
    motor_tau_s: 0.2
  - name: heavy-weak-slow
    description: the issue's lab drone - 30 % heavier, 8 % weaker, 150 ms motors
    mass_factor: 1.3
    thrust_factor: 0.92
    motor_tau_s: 0.15
  - name: high-drag
    description: 3x rotor drag
    rotor_drag_factor: 3.0
  - name: low-drag
    description: 0.5x rotor drag
    rotor_drag_factor: 0.5
  - name: asymmetric
    description: motors up to 5 % apart (M1 +3 %, M2 -2 %, M3 -1 %, M4 +1 %)
    motor_thrust_factors: [1.03, 0.98, 0.99, 1.01]
  - name: laggy-mocap
    description: 30 ms mocap latency, 3 mm noise, 5 % dropped frames
    mocap_latency_s: 0.03
    mocap_noise_m: 0.003
    mocap_drop_probability: 0.05
  - name: worst-beyond
    description: beyond the ranges - 35 % heavier, 10 % weaker, 200 ms motors, 2x drag, 30 ms mocap latency
    mass_factor: 1.35
    thrust_factor: 0.9
    motor_tau_s: 0.2
    rotor_drag_factor: 2.0
    mocap_latency_s: 0.03
