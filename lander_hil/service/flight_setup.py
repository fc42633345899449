"""Flight set-up: everything before the first setpoint, as a small explicit state machine.

    MOCAP ──▶ LINK ──▶ DRONE_STATE ──▶ PARAMS ──▶ ESTIMATOR ──▶ DRONE_STATE_AGAIN ──▶ READY
      └──────────┴──────────┴──────────────┴───────────┴────────────────┴──────────▶ FAILED

- MOCAP: both bodies seen (the mocap pump counts them), within `FlightPlan.mocap_wait_s`.
- LINK: the Crazyflie connected (`connect_timeout_s`).
- DRONE_STATE: its supervisor bits and stabilizer.stop read: a locked, crashed, tumbled or already
  flying drone is refused before anything is sent to it, and let go without a stop that could cut
  another ground station's flight.  Passing it clears the drone for extpose (`drone_cleared`).
- PARAMS: the firmware params written and read back (skipped when there are none).
- ESTIMATOR: the onboard Kalman filter reset and converged on the streamed extpose.
- DRONE_STATE_AGAIN: the drone's state checked once more, after configuring it.

Every stage's failure is a `FlightSetupError` whose `stage` names it (a refusal by the drone's
own state: `DroneRefusedError`, stage "drone_state"); the service records it as a
`preflight_failed` event and nothing was flown.  The Pilot's own preflight (mocap rates,
battery, volume) follows in the control loop.  Each change is checked against `TRANSITIONS`.
"""

from __future__ import annotations

import asyncio
import enum
from typing import Any, Awaitable, Callable, Mapping

from lander_hil.core.controllers import wants_firmware_thrust

__all__ = ["SetupStage", "TRANSITIONS", "FlightSetupError", "DroneRefusedError", "FlightSetup",
           "SUPERVISOR_WAIT_S", "MOCAP_POLL_S"]

#: Longest wait (s) for the drone's first supervisor state after the link is up (the status log
#: block comes every 0.1 s).
SUPERVISOR_WAIT_S = 2.0
#: How often the mocap stage looks at the pump's counts (s).
MOCAP_POLL_S = 0.02


class SetupStage(str, enum.Enum):
    MOCAP = "mocap"
    LINK = "link"
    DRONE_STATE = "drone_state"
    PARAMS = "params"
    ESTIMATOR = "estimator"
    DRONE_STATE_AGAIN = "drone_state_again"
    READY = "ready"
    FAILED = "failed"


_S = SetupStage
#: The only changes allowed: forward one stage, or to FAILED from any unfinished stage.
TRANSITIONS: dict[SetupStage, frozenset[SetupStage]] = {
    _S.MOCAP: frozenset({_S.LINK, _S.FAILED}),
    _S.LINK: frozenset({_S.DRONE_STATE, _S.FAILED}),
    _S.DRONE_STATE: frozenset({_S.PARAMS, _S.FAILED}),
    _S.PARAMS: frozenset({_S.ESTIMATOR, _S.FAILED}),
    _S.ESTIMATOR: frozenset({_S.DRONE_STATE_AGAIN, _S.FAILED}),
    _S.DRONE_STATE_AGAIN: frozenset({_S.READY, _S.FAILED}),
    _S.READY: frozenset(),
    _S.FAILED: frozenset(),
}


class FlightSetupError(RuntimeError):
    """Something needed before takeoff failed (mocap, link, params, estimator): nothing was flown.
    `stage` names the set-up stage that failed (SetupStage values; "drone_state" for a refusal)."""

    stage = "setup"

    def __init__(self, message: str, stage: str | None = None) -> None:
        super().__init__(message)
        if stage is not None:
            self.stage = stage


class DroneRefusedError(FlightSetupError):
    """The drone's own state forbids taking it over (locked, crashed, tumbled, already flying)."""

    stage = "drone_state"


class SetupTransitionError(RuntimeError):
    """A change the table does not allow: a bug in the set-up, never a drone's fault."""


class FlightSetup:
    """Runs the set-up stages in order against a link the factory makes; owns no socket itself.

    `seen` is the mocap pump's per-body sample count (read, never written); `event(now, kind,
    reason, data, say=...)` records a shell decision; `meta(**values)` adds to the log's meta.
    """

    def __init__(self, plan: Any, *, link_factory: Callable[[str, Any], Any], seen: Mapping[str, int],
                 mocap_error: Callable[[], str | None], mocap_names: Callable[[], str | None],
                 event: Callable[..., None], say: Callable[[str], None], meta: Callable[..., None],
                 clock: Callable[[], float]) -> None:
        self.plan = plan
        self._link_factory = link_factory
        self._seen = seen
        self._mocap_error = mocap_error
        self._mocap_names = mocap_names
        self._event = event
        self._say = say
        self._meta = meta
        self._clock = clock
        self.stage = SetupStage.MOCAP
        self._failed_at: SetupStage | None = None
        self.link: Any = None

    # ------------------------------------------------------------------ the machine
    def _enter(self, stage: SetupStage) -> None:
        if stage not in TRANSITIONS[self.stage]:
            raise SetupTransitionError(f"flight set-up: {self.stage.value} -> {stage.value} is not allowed")
        self.stage = stage

    @property
    def drone_cleared(self) -> bool:
        """The drone's state was checked and allows it: extpose may go to it."""
        return self.stage in (_S.PARAMS, _S.ESTIMATOR, _S.DRONE_STATE_AGAIN, _S.READY)

    @property
    def done(self) -> bool:
        return self.stage is _S.READY

    async def run(self) -> Any:
        """Every stage in order; returns the connected link.  FlightSetupError on a failure (the
        stage stays where it failed, then FAILED); an operator's Ctrl-C cancels it as it waits."""
        steps: tuple[tuple[SetupStage, Callable[[], Awaitable[None]]], ...] = (
            (_S.MOCAP, self._wait_for_bodies), (_S.LINK, self._connect),
            (_S.DRONE_STATE, lambda: self._check_drone_state("before configuring it")),
            (_S.PARAMS, self._apply_params), (_S.ESTIMATOR, self._reset_estimator),
            (_S.DRONE_STATE_AGAIN, lambda: self._check_drone_state("after configuring it")))
        for stage, step in steps:
            if stage is not self.stage:
                self._enter(stage)
            try:
                await step()
            except FlightSetupError:
                self._failed_at = self.stage
                self._enter(_S.FAILED)
                raise
            except asyncio.CancelledError:
                self._failed_at = self.stage
                self._enter(_S.FAILED)
                raise
        self._enter(_S.READY)
        return self.link

    def failed_stage(self) -> str:
        """The stage a failure or cancellation happened in."""
        return (self._failed_at or self.stage).value

    # ------------------------------------------------------------------ stages
    async def _wait_for_bodies(self) -> None:
        plan = self.plan
        deadline = self._clock() + plan.mocap_wait_s
        while self._clock() < deadline:
            if all(self._seen.values()):
                self._event(self._clock(), "mocap_up", f"both bodies seen on {plan.mocap_uri}", dict(self._seen))
                return
            if self._mocap_error():
                break
            await asyncio.sleep(MOCAP_POLL_S)
        missing = [b for b, n in self._seen.items() if not n]
        error = self._mocap_error()
        why = f" ({error})" if error else ""
        names = self._mocap_names()
        has = f"; the mocap system has: {names}" if names is not None else ""
        raise FlightSetupError(f"no pose of {', '.join(repr(b) for b in missing)} from {plan.mocap_uri} "
                               f"within {plan.mocap_wait_s:g} s{why}{has}: is the mocap running and are the "
                               f"rigid bodies named like mocap.drone_body / mocap.pad_body in the flight file?",
                               _S.MOCAP.value)

    async def _connect(self) -> None:
        plan = self.plan
        self.link = link = self._link_factory(plan.uri, plan.flight)
        if wants_firmware_thrust(plan.controller):
            try:
                link.require_thrust()
            except Exception as exc:  # noqa: BLE001 - a link that cannot report the thrust
                raise FlightSetupError(f"this policy observes the firmware's thrust, and the link to {plan.uri} "
                                       f"cannot report it: {exc}", _S.LINK.value) from exc
        self._say(f"connecting to {plan.uri} ...")
        try:
            await link.connect(timeout_s=plan.connect_timeout_s)
        except Exception as exc:  # noqa: BLE001 - any failure to connect is this stage's
            raise FlightSetupError(f"cannot connect to the Crazyflie at {plan.uri}: {exc}", _S.LINK.value) from exc
        self._event(self._clock(), "link_up", f"connected to {plan.uri}")

    async def _apply_params(self) -> None:
        params = dict(self.plan.params)
        if not params:
            return
        try:
            read_back = await self.link.apply_params(params)
        except Exception as exc:  # noqa: BLE001
            raise FlightSetupError(f"firmware params were not applied: {exc}", _S.PARAMS.value) from exc
        applied = {"params": params, "read_back": dict(read_back or {})}
        self._event(self._clock(), "params_applied", f"{len(params)} firmware params set and read back", applied)
        self._meta(firmware_params_applied=applied)

    async def _reset_estimator(self) -> None:
        try:
            await self.link.reset_estimator(timeout_s=self.plan.estimator_timeout_s)
        except Exception as exc:  # noqa: BLE001
            raise FlightSetupError(f"the drone's estimator did not converge on the mocap pose: {exc}",
                                   _S.ESTIMATOR.value) from exc
        self._event(self._clock(), "estimator_converged", "onboard estimator reset and converged on extpose")

    async def _check_drone_state(self, when: str) -> None:
        """Refuse a drone whose supervisor says it is locked, crashed, tumbled or already flying."""
        from lander_hil.firmware.supervisor import refusal_reasons

        link = self.link
        try:
            info = await link.wait_for_supervisor(SUPERVISOR_WAIT_S)
        except Exception as exc:  # noqa: BLE001
            raise DroneRefusedError(f"cannot read the drone's state: {exc}") from exc
        stop_value = None
        try:
            raw = link.param_values().get("stabilizer.stop")
            stop_value = int(float(raw)) if raw not in (None, "") else None
        except Exception:  # noqa: BLE001 - a drone without the param: the supervisor bits decide
            pass
        if info is None:
            self._event(self._clock(), "drone_state_unknown",
                        "the drone logs no supervisor.info (old firmware?): lock, crash and "
                        "flying state not checked")
        # a plain "cannot fly" may pass by itself: the Pilot's preflight waits for it (up to
        # safety.preflight_timeout_s); lock, crash, tumble and flying refuse now
        reasons = refusal_reasons(info, stabilizer_stop=stop_value, include_cannot_fly=False)
        data = {"supervisor_info": info, "stabilizer_stop": stop_value, "when": when}
        if reasons:
            self._event(self._clock(), "drone_refused", "; ".join(reasons), {**data, "reasons": reasons})
            raise DroneRefusedError("the drone refused " + when + ": " + "; ".join(reasons))
        self._event(self._clock(), "drone_state_ok",
                    f"the drone may fly ({when}; supervisor.info "
                    f"{'unknown' if info is None else f'0x{info:04x}'})", data, say=False)
