"""Gymnasium environment for training the landing policy: the real control core over a `SimRig`.

One env step = one policy decision.  Underneath runs eval's own lockstep loop
(`evaluation/lockstep.py`: per control period the rig advances and its mocap samples reach the
Pilot, then `control_tick` feeds the drone's telemetry, ticks the Pilot around a
`PolicyController` and sends its decision to the emulated firmware, and the tick is recorded for
the judge at its own time).  The env cuts its steps inside the tick at which the PolicyController
is due for a new action (`LockstepLoop.begin_tick`: the Pilot's estimates are made, the agent
gets the observation the controller builds from them; the next step's `finish_tick` flies the
agent's action).  So the observation (`PolicyController.policy_input` on the Pilot's own
estimates), the setpoint (estimated drone position + action_scale_m * action, shaped by the safety
layer), the touchdown detector and motor cut, and the landing judgement
(`evaluation.judge.judge_episode` on the episode's trace) are exactly what `lander-hil eval
--controller policy` sees: with randomisation off, an episode is bit for bit eval's episode of
the same flight and seed (tests/test_one_loop.py).

Action scale (measured, `python tools/policy_keepup.py`): a held setpoint `scale` metres ahead
of the drone gives it a top speed of about 1.85 * scale m/s per axis under the firmware's default
position gain (posCtlPid.xKp = 2; the velocity limit 1 m/s is not reached below scale 0.55).  The
paper's scale 0.1 gives 0.18 m/s: the drone cannot follow a 0.46 m/s pad.  We use 0.5 m
(0.93 m/s per axis: a 0.46 m/s pad is caught up from 1.5 m in about 3 s) and keep the firmware's
default gains; the scale is recorded in the model file.

Policy rate: 25 Hz (4 control ticks of 10 ms per step while the controller flies; the setpoint is
held between decisions, as `PolicyController` does in flight).  Episodes last the flight's `episode_s` (20 s).

Domain randomisation per episode (when `EnvConfig.randomise`): the scenario (pad path kind) from
`scenarios`, the flight's seeded pad path, start pose and the paper's wind (by the episode seed),
drone mass and rotor thrust (kf, or the max force of a force-map drone) within +-`mass_spread` /
+-`kf_spread` around the chosen drone model (`EnvConfig.drone`, `lander-hil train --drone`), the
motor time constants (`motor_tau_s`, spin-up and spin-down apart), rotor drag
(`rotor_drag_factor`), per-motor thrust asymmetry (`motor_asymmetry`), battery sag over the
episode (`battery_sag`; `World.vary_dynamics`, `World.set_motor_thrust_factors`), mocap position
noise, latency and frame drops within the configured ranges, and the drone's motion at hand-over
(the start manoeuvre: it flies towards a setpoint up to `start_offset_m` away for
`start_manoeuvre_s`, at least `MANOEUVRE_MIN_S`, before the Pilot's first tick: in a real flight
the policy takes over straight from the takeoff climb).  Without randomisation (or with
`start_offset_m` 0) an episode starts as eval's does: the Pilot ticks from the first control
period and hands over to the policy once the mocap has both bodies.

Episode ends: `terminated` when the Pilot has cut the motors and the drone has settled (landed or
not: judged), when the drone crashed (tilt over the judge's crash angle, or hit the floor), or
when the Pilot's safety layer took over (left the flight volume); `truncated` at the time cap.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from lander_hil.config.drone import with_drone
from lander_hil.config.flight import SCENARIOS, FlightConfig, load_flight
from lander_hil.core.controllers import PolicyController
from lander_hil.core.events import Decision, MissionState
from lander_hil.core.feedforward import DEFAULT_MAX_ACCEL_MPS2, DEFAULT_WINDOW_S, PadFeedforward
from lander_hil.core.observation import THRUST_FILTER_TAU_MAX_S, THRUST_FILTER_TAU_S, policy_input_layout
from lander_hil.core.pilot import Pilot
from lander_hil.types import PositionSetpoint, tilt_from_quat
from lander_hil.evaluation.judge import CRASH_TILT_RAD, EpisodeTrace, WorldFacts, judge_episode
from lander_hil.evaluation.lockstep import LockstepLoop
from lander_hil.policy.reward import RewardParams, step_reward, terminal_reward
from lander_hil.sim.rig import SimRig
from lander_hil.sim.variation import AirframeVariation

#: Default action scale (m per unit action); see the module docstring for the measurement.
DEFAULT_ACTION_SCALE_M = 0.5
#: Default policy rate (Hz): 4 ticks of the 100 Hz control loop per decision.
DEFAULT_POLICY_RATE_HZ = 25.0
#: Shortest randomised start manoeuvre (s): mocap samples gathered before the Pilot's first tick.
MANOEUVRE_MIN_S = 0.06
#: Height (m) of the drone's centre above the floor below which it has hit the floor.
FLOOR_HIT_HEIGHT_M = 0.04
#: Longest the env waits after the motor cut for the Pilot to finish settling (s).
MAX_SETTLE_S = 1.5


#: The EnvConfig settings that are domain randomisation (recorded in the model file's metadata).
RANDOMISATION_KEYS = ("randomise", "drone", "mass_spread", "kf_spread", "motor_tau_s", "rotor_drag_factor",
                      "motor_asymmetry", "battery_sag", "mocap_noise_m", "mocap_latency_s",
                      "mocap_drop_probability", "start_offset_m", "start_manoeuvre_s",
                      "low_margin_fraction", "low_margin_mass_factor", "low_margin_kf_factor",
                      "low_margin_motor_tau_s")


@dataclass(frozen=True)
class EnvConfig:
    """Everything the env varies or fixes; recorded in the training run's run.json."""

    scenarios: tuple[str, ...] = SCENARIOS
    action_scale_m: float = DEFAULT_ACTION_SCALE_M
    policy_rate_hz: float = DEFAULT_POLICY_RATE_HZ
    #: Low-pass time constant (s) of the setpoint offset, every control tick (0: none, the setpoint
    #: held between decisions); core/controllers.py PolicyController, recorded in the model file.
    action_filter_tau_s: float = 0.0
    #: The policy also observes the setpoint offset it is flying (the action filter's state;
    #: 18 inputs, policy file format 3; core/observation.py).
    observe_setpoint_offset: bool = False
    #: Frames in the policy input: the current one and history_frames - 1 earlier decisions' (an
    #: observation history, policy file format 4; core/observation.py).  1: memoryless.
    history_frames: int = 1
    #: The policy also observes the firmware's thrust command, low-passed (each frame's last entry;
    #: policy file format 6; core/observation.py): how hard the drone is working, which says how much
    #: thrust it has to spare.
    observe_thrust: bool = False
    #: The low-pass time constant (s) of that thrust (recorded in the model file).
    thrust_filter_tau_s: float = THRUST_FILTER_TAU_S
    #: The setpoint's lead on the pad's fitted acceleration (s^2; 0: none; policy file format 5,
    #: core/feedforward.py), over the last `pad_feedforward_window_s` of pad poses, clamped at
    #: `pad_feedforward_max_accel_mps2`.  In training it is in the loop like the action filter.
    pad_feedforward_gain_s2: float = 0.0
    pad_feedforward_window_s: float = DEFAULT_WINDOW_S
    pad_feedforward_max_accel_mps2: float = DEFAULT_MAX_ACCEL_MPS2
    physics_hz: float = 500.0
    randomise: bool = True
    mass_spread: float = 0.10                     # +- fraction of the airframe's mass
    kf_spread: float = 0.05                       # +- fraction of the rotor thrust constant
    #: Motor time constants (s), spin-up and spin-down drawn apart from this range (None: the
    #: drone model's own).  Flight identifications of the Crazyflie report 50-200 ms.
    motor_tau_s: tuple[float, float] | None = None
    #: Rotor drag as a multiple of the drone model's (bigger or damaged propellers, prop guards).
    rotor_drag_factor: tuple[float, float] = (1.0, 1.0)
    #: +- fraction by which each motor's thrust differs from the others (mismatched motors/props).
    motor_asymmetry: float = 0.0
    #: Fraction of thrust lost, linearly over the episode's `episode_s` (battery sag of a drone
    #: whose thrust is not battery-compensated), drawn from this range.
    battery_sag: tuple[float, float] = (0.0, 0.0)
    mocap_noise_m: tuple[float, float] = (0.0002, 0.002)
    mocap_latency_s: tuple[float, float] = (0.0, 0.02)
    mocap_drop_probability: tuple[float, float] = (0.0, 0.02)
    #: Before the policy takes over, the drone flies towards a setpoint up to this far (m, per axis)
    #: from its start for a random time in `start_manoeuvre_s`, so first decisions see moving drones
    #: too (a flight hands over right after the takeoff climb, at about +0.5 m/s).
    start_offset_m: float = 0.3
    start_manoeuvre_s: tuple[float, float] = (0.0, 0.6)
    #: Fraction of episodes flown by a low-thrust-margin drone: mass, thrust and motor lags drawn
    #: from the `low_margin_*` ranges instead of the spreads above (everything else as usual).
    #: Drawn independently, heavy AND weak AND slow is a fraction of a per cent of the episodes,
    #: yet it is the drone the firmware's attitude loop has the least to spare on; these episodes
    #: make it a stated share of training.
    low_margin_fraction: float = 0.0
    low_margin_mass_factor: tuple[float, float] = (1.0, 1.0)    # x the airframe's mass
    low_margin_kf_factor: tuple[float, float] = (1.0, 1.0)      # x the rotor thrust constant
    #: Motor time constants (s) of a low-margin episode (None: drawn from `motor_tau_s` as usual).
    low_margin_motor_tau_s: tuple[float, float] | None = None
    reward: RewardParams = field(default_factory=RewardParams)
    #: The drone model trained on (shipped name or absolute drones/*.yaml path; None: each flight's
    #: drone.model, else cf2).  The mass / thrust randomisation is centred on it.
    drone: str | None = None

    def __post_init__(self) -> None:
        # ranges read from JSON/YAML arrive as lists: hold them as tuples (hashable, comparable)
        for name in ("scenarios", "motor_tau_s", "rotor_drag_factor", "battery_sag", "mocap_noise_m",
                     "mocap_latency_s", "mocap_drop_probability", "start_manoeuvre_s",
                     "low_margin_mass_factor", "low_margin_kf_factor", "low_margin_motor_tau_s"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, tuple):
                object.__setattr__(self, name, tuple(value))
        unknown = [s for s in self.scenarios if s not in SCENARIOS]
        if not self.scenarios or unknown:
            raise ValueError(f"scenarios must be a non-empty subset of {list(SCENARIOS)}, got {list(self.scenarios)}")
        if not (math.isfinite(self.action_scale_m) and 0.0 < self.action_scale_m <= 2.0):
            raise ValueError(f"action_scale_m must be in (0, 2] m, got {self.action_scale_m!r}")
        if not (math.isfinite(self.policy_rate_hz) and self.policy_rate_hz > 0):
            raise ValueError(f"policy_rate_hz must be positive, got {self.policy_rate_hz!r}")
        if not (math.isfinite(self.action_filter_tau_s) and 0.0 <= self.action_filter_tau_s <= 1.0):
            raise ValueError(f"action_filter_tau_s must be in [0, 1] s, got {self.action_filter_tau_s!r}")
        if not (math.isfinite(self.thrust_filter_tau_s) and 0.0 < self.thrust_filter_tau_s <= THRUST_FILTER_TAU_MAX_S):
            raise ValueError(f"thrust_filter_tau_s must be in (0, {THRUST_FILTER_TAU_MAX_S:g}] s, "
                             f"got {self.thrust_filter_tau_s!r}")
        self.input_layout()                                                         # frames 1..HISTORY_FRAMES_MAX
        self.pad_feedforward()                                                      # its ranges
        for name in ("mass_spread", "kf_spread"):
            if not 0.0 <= getattr(self, name) < 0.5:
                raise ValueError(f"{name} must be in [0, 0.5), got {getattr(self, name)!r}")
        if not (math.isfinite(self.start_offset_m) and 0.0 <= self.start_offset_m <= 1.0):
            raise ValueError(f"start_offset_m must be in [0, 1] m, got {self.start_offset_m!r}")
        if not (math.isfinite(self.motor_asymmetry) and 0.0 <= self.motor_asymmetry <= 0.2):
            raise ValueError(f"motor_asymmetry must be in [0, 0.2], got {self.motor_asymmetry!r}")
        for name in ("motor_tau_s", "low_margin_motor_tau_s"):
            if getattr(self, name) is not None:
                lo, hi = getattr(self, name)
                if not (0.005 <= lo <= hi <= 1.0):
                    raise ValueError(f"{name} must be [low, high] s with 0.005 <= low <= high <= 1, got {[lo, hi]}")
        lo, hi = self.rotor_drag_factor
        if not (0.0 <= lo <= hi <= 10.0):
            raise ValueError(f"rotor_drag_factor must be [low, high] with 0 <= low <= high <= 10, got {[lo, hi]}")
        lo, hi = self.battery_sag
        if not (0.0 <= lo <= hi <= 0.3):
            raise ValueError(f"battery_sag must be [low, high] with 0 <= low <= high <= 0.3, got {[lo, hi]}")
        for name in ("mocap_noise_m", "mocap_latency_s", "mocap_drop_probability", "start_manoeuvre_s"):
            lo, hi = getattr(self, name)
            if not (0.0 <= lo <= hi):
                raise ValueError(f"{name} must be [low, high] with 0 <= low <= high, got {[lo, hi]}")
        if not (math.isfinite(self.low_margin_fraction) and 0.0 <= self.low_margin_fraction <= 1.0):
            raise ValueError(f"low_margin_fraction must be in [0, 1], got {self.low_margin_fraction!r}")
        for name in ("low_margin_mass_factor", "low_margin_kf_factor"):
            lo, hi = getattr(self, name)
            if not (0.3 <= lo <= hi <= 2.0):
                raise ValueError(f"{name} must be [low, high] factors with 0.3 <= low <= high <= 2, got {[lo, hi]}")

    def input_layout(self) -> tuple[str, ...]:
        """The policy input's layout these settings give (core/observation.py)."""
        return policy_input_layout(self.observe_setpoint_offset, self.history_frames, self.observe_thrust)

    def pad_feedforward(self) -> PadFeedforward | None:
        """The controller's pad feedforward (None when its gain is 0)."""
        return PadFeedforward.from_settings(self.pad_feedforward_gain_s2, self.pad_feedforward_window_s,
                                            self.pad_feedforward_max_accel_mps2)

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["scenarios"] = list(self.scenarios)
        return d

    def randomisation(self) -> dict[str, Any]:
        """The domain-randomisation ranges alone (what run.json and the model file record)."""
        d = self.as_dict()
        return {k: d[k] for k in RANDOMISATION_KEYS}


class _ActionSlot:
    """The 'policy' the PolicyController calls: it returns the action the agent set for this step."""

    def __init__(self, scale: float, rate: float, filter_tau_s: float = 0.0,
                 layout: tuple[str, ...] = policy_input_layout(False),
                 thrust_filter_tau_s: float = THRUST_FILTER_TAU_S) -> None:
        self.metadata = SimpleNamespace(action_scale_m=scale, control_rate_hz=rate,
                                        action_filter_tau_s=filter_tau_s, observation_layout=layout,
                                        thrust_filter_tau_s=thrust_filter_tau_s)
        self.action = np.zeros(3)
        self.calls = 0
        self.last_observation: np.ndarray | None = None

    def act(self, observation: np.ndarray) -> np.ndarray:
        self.calls += 1
        self.last_observation = observation
        return self.action


class LanderEnv(gym.Env):
    """Land on the (moving) pad; observation (15,) in [-1, 1] (18 with `observe_setpoint_offset`, one
    more with `observe_thrust`, times `history_frames`), action (3,) in [-1, 1]."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, *, flights: Sequence[FlightConfig] | None = None) -> None:
        super().__init__()
        self.config = config or EnvConfig()
        cfg = self.config
        self.flights = {f.scenario: f for f in flights} if flights else {s: load_flight(s) for s in cfg.scenarios}
        if cfg.drone is not None:
            self.flights = {k: with_drone(f, cfg.drone) for k, f in self.flights.items()}
        missing = [s for s in cfg.scenarios if s not in self.flights]
        if missing:
            raise ValueError(f"no flight given for scenario(s) {missing}")
        rates = {f.control_rate_hz for f in self.flights.values()}
        if len(rates) != 1:
            raise ValueError(f"all flights must share one control rate, got {sorted(rates)} Hz")
        self.control_rate_hz = rates.pop()
        ticks = self.control_rate_hz / cfg.policy_rate_hz
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
            raise ValueError(f"policy_rate_hz {cfg.policy_rate_hz:g} must divide the control rate "
                             f"{self.control_rate_hz:g} Hz")
        self.ticks_per_step = int(round(ticks))
        self.control_dt = 1.0 / self.control_rate_hz
        self.step_dt = self.ticks_per_step * self.control_dt
        self.observation_layout = cfg.input_layout()
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (len(self.observation_layout),), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.rig: SimRig | None = None
        self.pilot: Pilot | None = None
        self.flight: FlightConfig | None = None
        self.scenario = ""
        self.episode_seed = 0
        self._slot = _ActionSlot(cfg.action_scale_m, cfg.policy_rate_hz, cfg.action_filter_tau_s,
                                 self.observation_layout, cfg.thrust_filter_tau_s)
        self.loop: LockstepLoop | None = None
        self._controller: PolicyController | None = None
        self._t = 0.0
        self._prev_distance: float | None = None
        self._done = True
        self._result = None          # the judge's LandingResult once an episode has been judged
        self._motor_gains: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
        self._sag = 0.0              # fraction of thrust lost over the episode (battery sag)
        self.airframe: dict[str, float] = {}
        self.hover_thrust_fraction = 0.0   # weight / full thrust of this episode's drone (set by reset)
        self._brake_weight = 1.0           # the share of the late-braking price it pays (set by reset)

    # ------------------------------------------------------------------ episode set-up
    def _episode_flight(self, rng: np.random.Generator, scenario: str) -> FlightConfig:
        base = self.flights[scenario]
        cfg = self.config
        if not cfg.randomise:
            return base
        mocap = base.mocap.model_copy(update={
            "position_noise_m": float(rng.uniform(*cfg.mocap_noise_m)),
            "latency_s": float(rng.uniform(*cfg.mocap_latency_s)),
            "drop_probability": float(rng.uniform(*cfg.mocap_drop_probability))})
        return base.model_copy(update={"mocap": mocap})

    def _randomise_airframe(self, rig: SimRig, rng: np.random.Generator) -> dict[str, float]:
        """Scale the drone's mass (pybullet body) and thrust constant (the world's rotor model)."""
        cfg = self.config
        # drawn only where the setting is on, so an EnvConfig without it draws exactly the numbers
        # it always did (same episodes for a seed)
        low_margin = cfg.low_margin_fraction > 0 and bool(rng.uniform() < cfg.low_margin_fraction)
        if low_margin:
            mass_factor = float(rng.uniform(*cfg.low_margin_mass_factor))
            kf_factor = float(rng.uniform(*cfg.low_margin_kf_factor))
        else:
            mass_factor = float(rng.uniform(1 - cfg.mass_spread, 1 + cfg.mass_spread))
            kf_factor = float(rng.uniform(1 - cfg.kf_spread, 1 + cfg.kf_spread))
        facts: dict[str, float] = {"mass_factor": mass_factor, "kf_factor": kf_factor}
        if cfg.low_margin_fraction > 0:
            facts["low_margin"] = float(low_margin)
        # drawn only where the range is not a point (as above)
        tau_up = tau_down = None
        tau_range = cfg.low_margin_motor_tau_s if low_margin and cfg.low_margin_motor_tau_s else cfg.motor_tau_s
        if tau_range is not None:
            tau_up, tau_down = (float(v) for v in rng.uniform(*tau_range, 2))
            facts.update(motor_tau_up_s=tau_up, motor_tau_down_s=tau_down)
        drag = 1.0
        if cfg.rotor_drag_factor != (1.0, 1.0):
            drag = float(rng.uniform(*cfg.rotor_drag_factor))
            facts["rotor_drag_factor"] = drag
        AirframeVariation(mass_factor=mass_factor, kf_factor=kf_factor, motor_tau_up_s=tau_up,
                          motor_tau_down_s=tau_down, rotor_drag_factor=drag).apply(rig.world)
        self._motor_gains = (1.0, 1.0, 1.0, 1.0)
        if cfg.motor_asymmetry > 0:
            self._motor_gains = tuple(float(g) for g in 1.0 + rng.uniform(-cfg.motor_asymmetry, cfg.motor_asymmetry, 4))
            facts.update({f"motor{i + 1}_thrust_factor": g for i, g in enumerate(self._motor_gains)})
        self._sag = 0.0
        if cfg.battery_sag != (0.0, 0.0):
            self._sag = float(rng.uniform(*cfg.battery_sag))
            facts["battery_sag"] = self._sag
        self._apply_motor_gains()
        return facts

    def _apply_motor_gains(self) -> None:
        """This episode's per-motor asymmetry times the battery sag reached by now."""
        if self._sag == 0.0 and self._motor_gains == (1.0, 1.0, 1.0, 1.0):
            return
        left = 1.0 - self._sag * min(1.0, self._t / self.flight.episode_s)  # type: ignore[union-attr]
        self.rig.world.set_motor_thrust_factors(tuple(g * left for g in self._motor_gains))  # type: ignore[union-attr]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """New episode; `options` may fix {"scenario": "lmpl", "episode_seed": 123}."""
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        scenario = options.get("scenario") or self.config.scenarios[int(rng.integers(len(self.config.scenarios)))]
        if scenario not in self.flights:
            raise ValueError(f"unknown scenario {scenario!r}; this env has {sorted(self.flights)}")
        self.episode_seed = int(options.get("episode_seed", rng.integers(0, 2**31 - 1)))
        ep_rng = np.random.default_rng(self.episode_seed)
        self.scenario = scenario
        self.flight = self._episode_flight(ep_rng, scenario)
        if self.rig is not None:
            self.rig.close()
        self.rig = SimRig(self.flight, self.episode_seed, physics_hz=self.config.physics_hz, airborne_start=True)
        self._t = 0.0
        self._motor_gains, self._sag = (1.0, 1.0, 1.0, 1.0), 0.0
        self.airframe = self._randomise_airframe(self.rig, ep_rng) if self.config.randomise else {}
        # how little this drone has to spare for braking (the late-braking price may be weighted by
        # it; the policy is not told, though it may see the firmware's thrust command, format 6)
        self.hover_thrust_fraction = self.rig.world.hover_thrust_fraction
        self._brake_weight = self.config.reward.brake_weight(self.hover_thrust_fraction)
        controller = PolicyController(self._slot, action_scale_m=self.config.action_scale_m,
                                      control_rate_hz=self.config.policy_rate_hz,
                                      action_filter_tau_s=self.config.action_filter_tau_s,
                                      pad_feedforward=self.config.pad_feedforward())
        self._controller = controller
        self.pilot = Pilot(self.flight, controller, airborne_start=True)
        self.loop = loop = LockstepLoop(self.rig, self.pilot)
        self._slot.action = np.zeros(3)
        rig = self.rig
        # randomised: the drone flies towards a nearby setpoint for a while first (the Pilot sees
        # the mocap but does not tick yet), so the policy takes over a moving drone, as in a flight
        # right after the takeoff climb.  Otherwise the episode starts as eval's does: the Pilot
        # ticks from the first control period and hands over once the mocap has both bodies.
        manoeuvre = self.config.randomise and self.config.start_offset_m > 0
        if manoeuvre:
            start = rig.world.drone_state().position
            off = ep_rng.uniform(-self.config.start_offset_m, self.config.start_offset_m, 3)
            target = PositionSetpoint(start[0] + off[0], start[1] + off[1], start[2] + off[2], rig.start_yaw_rad)
            until = max(MANOEUVRE_MIN_S, float(ep_rng.uniform(*self.config.start_manoeuvre_s)))
            while rig.t < until - 1e-9:
                loop.drone.send_setpoint(rig.t, target)
                loop.advance()
        self._prev_distance = None
        self._done = False
        self._steps = 0
        if self._to_next_decision(advance_first=not manoeuvre) is not None or not loop.tick_begun:
            raise RuntimeError(f"the Pilot never handed the drone to the policy: {self.pilot.outcome or self.pilot.state.value}")
        return self._observation(), {"scenario": scenario, "episode_seed": self.episode_seed, **self.airframe}

    def _observation(self) -> np.ndarray:
        """What the PolicyController gives its policy in the begun tick (the same estimates, the
        same `policy_input`); at the time cap (no tick begun) what it would give at this time."""
        pilot, loop, controller = self.pilot, self.loop, self._controller
        assert pilot is not None and loop is not None and controller is not None
        if loop.tick_begun:
            drone, pad = pilot.drone, pilot.pad
        else:
            drone, pad = pilot.estimates(self._t)
        if drone is None or pad is None:
            return np.zeros(len(self.observation_layout), dtype=np.float32)
        return controller.policy_input(self._t, drone, pad)

    # ------------------------------------------------------------------ stepping
    def _to_next_decision(self, *, advance_first: bool = True) -> tuple[str, str] | None:
        """Run control periods until a tick asks the policy for a new action (left begun: the agent
        answers in the next step), or the episode ends: ("landed" | "failed", why)."""
        loop, pilot, controller = self.loop, self.pilot, self._controller
        assert loop is not None and pilot is not None and controller is not None and self.flight is not None
        advance = advance_first
        while True:
            if advance:
                loop.advance()
                self._t = loop.t
                if pilot.mission_start is not None and self._t - pilot.mission_start >= self.flight.episode_s - 1e-9:
                    return None    # the time cap: step() says truncated; this tick (where the Pilot's
                                   # own time-cap landing would begin) is not flown
            advance = True
            if loop.begin_tick() and controller.due(loop.t):
                return None
            outcome = self._check(loop.finish_tick())
            if outcome is not None:
                return outcome

    def _check(self, decision: Decision) -> tuple[str, str] | None:
        """After a tick: the episode's end, if this tick ended it."""
        st = decision.state
        if st is MissionState.TOUCHDOWN or st.finished:
            return self._settle_and_judge()
        if st is MissionState.LANDING_SAFE:
            pilot = self.pilot
            return "failed", "safety layer took over: " + (pilot.events[-1].reason if pilot.events else "")  # type: ignore[union-attr]
        pos, orn, _, _ = self.rig.world.drone_raw()  # type: ignore[union-attr]
        if tilt_from_quat(orn) > CRASH_TILT_RAD:
            return "failed", f"crash: tilted over {math.degrees(CRASH_TILT_RAD):.0f} deg"
        if pos[2] < FLOOR_HIT_HEIGHT_M:
            return "failed", "hit the floor"
        return None

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done or self.rig is None or self.pilot is None:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (3,):
            raise ValueError(f"action must have 3 values (dx, dy, dz), got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has non-finite values: {a.tolist()}")
        self._slot.action = np.clip(a, -1.0, 1.0)
        rig, pilot, loop = self.rig, self.pilot, self.loop
        assert loop is not None and loop.tick_begun
        if self._sag:
            self._apply_motor_gains()
        # the begun tick flies this action; then control periods up to the next decision
        result = self._check(loop.finish_tick())
        if result is None:
            result = self._to_next_decision()
        outcome, why = result if result is not None else (None, "")   # "landed" / "failed" -> terminated
        self._steps += 1
        dstate = rig.world.drone_state()
        pstate = rig.world.pad_state()
        terms = step_reward(dstate.position, dstate.velocity, pstate.position, pstate.velocity,
                            pad_half_size_m=rig.world.pad_half_size_m, previous_distance_m=self._prev_distance,
                            dt_s=self.step_dt, params=self.config.reward, brake_weight=self._brake_weight)
        self._prev_distance = terms.distance_m
        reward = terms.reward
        info: dict[str, Any] = {"scenario": self.scenario, "reward_case": terms.case}
        mission_t = self._t - (pilot.mission_start if pilot.mission_start is not None else 0.0)
        terminated = outcome is not None
        truncated = not terminated and mission_t >= self.flight.episode_s - 1e-9  # type: ignore[union-attr]
        if terminated:
            precision = self._result.precision_m if outcome == "landed" else None
            reward += terminal_reward(outcome, precision_m=precision, pad_half_size_m=rig.world.pad_half_size_m,
                                      params=self.config.reward,
                                      touchdown_speed_mps=self._result.touchdown_speed_mps if outcome == "landed" else None)
            info.update(outcome=why, is_success=outcome == "landed", precision_m=precision,
                        time_s=mission_t)
        elif truncated:
            info.update(outcome="time cap reached in flight", is_success=False, precision_m=None, time_s=mission_t)
        self._done = terminated or truncated
        return self._observation(), float(reward), terminated, truncated, info

    def _settle_and_judge(self) -> tuple[str, str]:
        """Keep ticking (motors off) until the Pilot is done settling, then judge the trace."""
        pilot, loop = self.pilot, self.loop
        assert pilot is not None and loop is not None and self.rig is not None
        deadline = self._t + MAX_SETTLE_S
        while not pilot.state.finished and self._t < deadline:
            loop.advance()
            self._t = loop.t
            loop.tick()
        self._result = judge_episode(loop.trace(), WorldFacts(self.rig.world.pad_half_size_m,
                                                              self.flight.episode_s))  # type: ignore[union-attr]
        return ("landed" if self._result.success else "failed"), self._result.outcome

    def episode_trace(self) -> EpisodeTrace:
        """The judge's trace of the episode so far (one row per control tick, at the tick's time)."""
        if self.loop is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self.loop.trace()

    def close(self) -> None:
        if self.rig is not None:
            self.rig.close()
            self.rig = None
