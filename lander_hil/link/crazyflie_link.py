"""The service's link to a Crazyflie, on cflib, for `radio://` and `udp://` alike.

cflib is threaded and has no timeouts of its own (its UDP driver never retries; `open_link` can
wait for ever).  This class adds what a flight needs: a bounded connect, a verified parameter
set, an estimator reset that waits for convergence, telemetry from two log blocks, a lost-link
detector, and a clean stop.  cflib callbacks run on cflib's threads; every state change they
cause is handed to the asyncio loop with `call_soon_threadsafe`, and the only thing they write
directly is the time of the last packet (one float, read by the loop's watchdog).
"""

from __future__ import annotations

import asyncio
import difflib
import logging
import math
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple

from lander_hil.firmware.supervisor import (SUP_ARMED, SUP_CAN_BE_ARMED, SUP_CAN_FLY, SUP_CRASHED,
                                         SUP_FLYING, SUP_LOCKED, SUP_TUMBLED)
from lander_hil.types import Quat, Vec3
from lander_hil.firmware.params import ParamError, check_set, lookup

log = logging.getLogger(__name__)

#: Log variables of the two telemetry blocks, with cflib's fetch type names.  A variable the
#: drone's TOC lacks is left out with a warning (older firmware has no supervisor.info).
STATE_VARIABLES = (("stateEstimate.x", "float"), ("stateEstimate.y", "float"),
                   ("stateEstimate.z", "float"), ("stateEstimate.vx", "float"),
                   ("stateEstimate.vy", "float"), ("stateEstimate.vz", "float"))
STATUS_VARIABLES = (("pm.vbat", "float"), ("pm.state", "int8_t"),
                    ("supervisor.info", "uint16_t"), ("stabilizer.roll", "float"),
                    ("stabilizer.pitch", "float"), ("stabilizer.yaw", "float"))
KALMAN_VARIANCES = ("kalman.varPX", "kalman.varPY", "kalman.varPZ")
#: The motor block, for identifying the airframe from a flight log (`lander-hil identify`): the
#: four motor commands and the battery voltage at 100 Hz, stamped with the drone's own clock.
#:
#: Radio budget.  A log packet carries a 1-byte CRTP header, the block id (1), the drone's 24-bit
#: millisecond timestamp (3) and at most 26 data bytes.  This block fetches motor.m1..m4 (uint32
#: on the drone, at most 65535) as uint16 (4 x 2 = 8 bytes) and pm.vbat as float (4): 12 data
#: bytes, a 17-byte packet, 100 packets/s.  With the state block (6 floats = 24 bytes, 50 Hz) and
#: the status block (float, int8, uint16, 3 floats = 19 bytes, 10 Hz) the drone sends 160 log
#: packets/s (about 4.6 kB/s including headers).  On the radio each exchange is one packet from
#: the ground station and the drone's reply in its acknowledgement; the ground station sends 200
#: packets/s (setpoint and extpose at 100 Hz each) and cflib's radio driver polls with empty packets
#: when it has nothing to send, so the 160 telemetry packets ride in acknowledgements that flow
#: anyway: the 200 exchanges a second carry them (at most one telemetry packet each) with 20 %
#: to spare.  An exchange takes on the order of 1 ms (mostly the USB round trip; an estimate, not a
#: figure measured here), so the channel has room for several hundred more.
#: `motor_period_ms=None` leaves the block out (e.g. on a congested channel).
MOTOR_VARIABLES = (("motor.m1", "uint16_t"), ("motor.m2", "uint16_t"), ("motor.m3", "uint16_t"),
                   ("motor.m4", "uint16_t"), ("pm.vbat", "float"))
#: The firmware's collective thrust command, for a policy that observes it (`require_thrust`).  It
#: rides in the motor block (16 data bytes then, the same 100 packets/s): a block of its own would
#: add 100 packets/s to the 160 that the 200 exchanges a second carry.
THRUST_VARIABLE = ("stabilizer.thrust", "float")
#: Motor samples kept until the owner drains them (10 s at 100 Hz).
MOTOR_QUEUE_LEN = 1000

# `supervisor.info` bits (crtp.md §7): SUP_* from firmware/supervisor.py, re-exported here.
__all__ = ["CrazyflieLink", "LinkError", "Telemetry", "SUP_CAN_BE_ARMED", "SUP_ARMED", "SUP_CAN_FLY",
           "SUP_FLYING", "SUP_TUMBLED", "SUP_LOCKED", "SUP_CRASHED"]

RADIO_HINT = ("for radio:// check that the Crazyradio is plugged in, that its firmware is "
              "current, that your user may open it (udev rule, see README), and that the "
              "Crazyflie is on and uses the same channel/address")
UDP_HINT = "for udp:// check that `lander-hil sim` (or another simulator) is running on that port"
#: Said when the drone never answered at all: the simulator serves one ground station at a time,
#: and a radio drone in use answers the station that holds it.
SILENT_HINT = ("if it is up, another ground station (lander-hil fly, a cflib script, cfclient) "
               "may hold it: `lander-hil sim` serves one client at a time and ignores the others")


class LinkError(RuntimeError):
    """The link could not do what was asked: no answer, lost, or the drone refused."""


@dataclass
class Telemetry:
    """The latest values the drone reported; `*_t` are local monotonic receive times (s)."""

    battery_v: float | None = None
    battery_t: float | None = None
    pm_state: int | None = None              # 0 battery, 1 charging, 2 charged, 3 low, 4 shutdown
    supervisor_info: int | None = None
    supervisor_t: float | None = None
    position: Vec3 | None = None             # onboard estimate (m, world)
    velocity: Vec3 | None = None             # m/s
    estimate_t: float | None = None
    attitude_deg: Vec3 | None = None         # roll, pitch, yaw as the firmware logs them (deg)
    thrust: float | None = None              # stabilizer.thrust (0-65535), with `require_thrust`
    thrust_t: float | None = None
    drone_time_ms: int | None = None         # the firmware's own log timestamp

    def _bit(self, bit: int) -> bool | None:
        return None if self.supervisor_info is None else bool(self.supervisor_info >> bit & 1)

    @property
    def armed(self) -> bool | None:
        return self._bit(SUP_ARMED)

    @property
    def can_fly(self) -> bool | None:
        return self._bit(SUP_CAN_FLY)

    @property
    def flying(self) -> bool | None:
        return self._bit(SUP_FLYING)

    @property
    def tumbled(self) -> bool | None:
        return self._bit(SUP_TUMBLED)

    @property
    def locked(self) -> bool | None:
        return self._bit(SUP_LOCKED)

    @property
    def crashed(self) -> bool | None:
        return self._bit(SUP_CRASHED)


class MotorSample(NamedTuple):
    """One packet of the motor block: the drone's timestamp (ms since boot), the local monotonic
    receive time (s), the four motor commands (0..65535) and the battery voltage (V)."""

    drone_time_ms: int
    received_t: float
    m1: int
    m2: int
    m3: int
    m4: int
    vbat: float


def _same_on_the_wire(spec_type: str, asked: float, echoed: str) -> bool:
    """Whether the drone's echo equals what was asked, after the firmware type's rounding."""
    try:
        got = float(echoed)
    except ValueError:
        return False
    if spec_type == "float":
        (asked32,) = struct.unpack("<f", struct.pack("<f", asked))
        return got == asked32 or math.isclose(got, asked32, rel_tol=1e-6, abs_tol=1e-12)
    return got == int(asked)


#: How long closing cflib may take before the link gives up on it (s): it joins cflib's receive
#: thread, about 1 s over UDP; a deadlocked cflib thread is abandoned after this, not waited for.
CLOSE_TIMEOUT_S = 3.0


def _without_latency_pings(cf: Any) -> None:
    """Switch off cflib's latency ping thread (LinkStatistics) on this Crazyflie.

    cflib 0.1.34 deadlocks when a send fails while that thread waits for the send lock: the failing
    sender holds the lock and its link-error callback joins the ping thread, which waits for the
    lock (seen when the simulated drone vanished: `close_link` then hung for ever and the process
    could not exit).  lander-hil does not use cflib's latency figures (the link measures its own
    silence, `link_lost_after_s`), so the thread is never started; the statistics object stays.
    """
    stats = getattr(cf, "link_statistics", None)
    if stats is not None:
        stats.start = lambda: None
        stats.stop = lambda: None


async def _in_daemon_thread(fn: Callable[..., Any], *args: Any, what: str, timeout_s: float | None = None) -> Any:
    """Run a blocking cflib call in a daemon thread of its own and await it (at most `timeout_s`).

    Not the event loop's default executor: asyncio.run() joins that executor's threads at exit,
    so one cflib call that never returns (a cflib deadlock, a radio that stopped answering USB)
    would freeze the ground station at the end of a flight, Ctrl-C included.  A daemon thread that
    hangs is abandoned with a warning and dies with the process.
    """
    loop = asyncio.get_running_loop()
    done: asyncio.Future = loop.create_future()

    def settle(result: Any, exc: BaseException | None) -> None:
        if not done.done():
            done.set_exception(exc) if exc is not None else done.set_result(result)

    def work() -> None:
        try:
            result, error = fn(*args), None
        except BaseException as exc:  # noqa: BLE001 - handed to the awaiting task
            result, error = None, exc
        try:
            loop.call_soon_threadsafe(settle, result, error)
        except RuntimeError:   # the loop is gone: nobody waits for this call any more
            pass

    threading.Thread(target=work, name=f"cflib: {what}", daemon=True).start()
    if timeout_s is None:
        return await done
    try:
        return await asyncio.wait_for(asyncio.shield(done), timeout_s)
    except asyncio.TimeoutError:
        log.warning("%s did not finish within %g s (cflib is stuck): going on without it", what, timeout_s)
        return None


class CrazyflieLink:
    """One Crazyflie over cflib; use from one asyncio loop (see docs/interfaces.md)."""

    def __init__(self, uri: str, *, cache_dir: str | None = None, state_period_ms: int = 20,
                 status_period_ms: int = 100, link_lost_after_s: float = 0.25,
                 on_link_lost: Callable[[str], None] | None = None, motor_period_ms: int | None = 10) -> None:
        if not uri.startswith(("radio://", "udp://", "usb://", "debug://")):
            raise LinkError(f"unsupported Crazyflie URI {uri!r}: use radio://0/80/2M/E7E7E7E7E7 "
                            "or udp://127.0.0.1:19850")
        for period in (state_period_ms, status_period_ms) + ((motor_period_ms,) if motor_period_ms else ()):
            if not 10 <= period <= 2540:
                raise LinkError(f"log period {period} ms outside cflib's 10..2540 ms")
        self.uri = uri
        self._cache_dir = cache_dir
        self._state_period_ms, self._status_period_ms = state_period_ms, status_period_ms
        self._motor_period_ms = motor_period_ms
        self._report_thrust = False
        #: Motor-block samples not yet taken by the owner (`drain_motor_samples`), oldest first.
        self.motor_samples: deque[MotorSample] = deque(maxlen=MOTOR_QUEUE_LEN)
        self._lost_after_s = link_lost_after_s
        self._on_link_lost = on_link_lost
        self.telemetry = Telemetry()
        self.link_lost = False
        self.link_lost_reason = ""
        self.dropped_sends = 0
        self._cf = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._connected = False
        self._last_rx = 0.0                   # monotonic; written by cflib's thread
        self._watchdog: asyncio.Task | None = None
        self._log_configs: list = []

    # ------------------------------------------------------------------ connect / close
    async def connect(self, timeout_s: float = 10.0) -> None:
        """Open the link and wait for every param value (cflib's 'fully connected')."""
        import cflib.crtp
        from cflib.crazyflie import Crazyflie

        if self._cf is not None:
            raise LinkError("already connected; close() first")
        loop = self._loop = asyncio.get_running_loop()
        cflib.crtp.init_drivers()
        cf = self._cf = Crazyflie(rw_cache=self._cache_dir)
        _without_latency_pings(cf)
        ready: asyncio.Future = loop.create_future()

        def resolve(exc: Exception | None) -> None:
            if not ready.done():
                ready.set_exception(exc) if exc else ready.set_result(None)

        cf.fully_connected.add_callback(lambda uri: loop.call_soon_threadsafe(resolve, None))
        cf.connection_failed.add_callback(lambda uri, msg: loop.call_soon_threadsafe(
            resolve, LinkError(f"cannot connect to {uri}: {msg.splitlines()[0]}; {self._hint()}")))
        cf.connection_lost.add_callback(lambda uri, msg: loop.call_soon_threadsafe(
            self._lost, f"cflib reports the connection lost: {msg.splitlines()[0]}"))
        cf.packet_received.add_callback(self._packet_seen)
        try:
            await _in_daemon_thread(cf.open_link, self.uri, what="opening the link")
            await asyncio.wait_for(ready, timeout_s)
        except asyncio.TimeoutError:
            heard = self._last_rx > 0.0
            await self._shutdown_cflib(command_motors=False)
            if not heard:
                raise LinkError(f"the drone at {self.uri} never answered within {timeout_s:g} s; "
                                f"{self._hint()}; {SILENT_HINT}") from None
            raise LinkError(f"no complete answer from {self.uri} within {timeout_s:g} s; "
                            f"{self._hint()}") from None
        except BaseException:
            await self._shutdown_cflib(command_motors=False)
            raise
        if self._report_thrust and THRUST_VARIABLE[0] not in self._log_names():
            await self._shutdown_cflib(command_motors=False)
            raise LinkError(f"the drone at {self.uri} logs no {THRUST_VARIABLE[0]}, and this flight's policy "
                            "observes the firmware's thrust: fly a firmware that logs it, or a policy that does "
                            "not observe it")
        self._connected = True
        self._last_rx = time.monotonic()
        self._start_telemetry()
        self._watchdog = loop.create_task(self._watch_link())
        log.info("connected to %s (%d params, %d log variables)", self.uri,
                 len(self.param_names()), len(self._log_names()))

    def require_thrust(self) -> None:
        """Log the firmware's thrust command with the motor block (before `connect`): the flight's
        policy observes it, so `connect` fails if the drone does not log it."""
        if self._cf is not None:
            raise LinkError("require_thrust() must come before connect()")
        if not self._motor_period_ms:
            raise LinkError("the thrust rides in the motor log block, which this link was built without "
                            "(motor_period_ms=None)")
        self._report_thrust = True

    def _hint(self) -> str:
        return RADIO_HINT if self.uri.startswith(("radio://", "usb://")) else UDP_HINT

    async def close(self, *, command_motors: bool = True) -> None:
        """Stop cleanly: stop setpoint, notify-setpoint-stop, stop the logs, close cflib.

        `command_motors=False` lets go of a drone this link never flew (refused in preflight, e.g.
        flying under another ground station): nothing that touches the motors is sent, not even
        the all-zero setpoint cflib's close_link sends (crtp.md §0.10), which would cut them.
        """
        if self._cf is None:
            return
        if command_motors and self._connected and not self.link_lost:
            self.send_stop()
            self.send_notify_setpoint_stop()
            for lc in self._log_configs:
                try:
                    lc.stop()
                    lc.delete()
                except Exception:   # a dying link may refuse; closing matters more
                    pass
        if self._watchdog is not None:
            self._watchdog.cancel()
            self._watchdog = None
        await self._shutdown_cflib(command_motors=command_motors)

    async def _shutdown_cflib(self, *, command_motors: bool = True) -> None:
        cf, self._cf, self._connected = self._cf, None, False
        self._log_configs = []
        if cf is not None:
            if not command_motors and cf.link is not None:
                # close the driver first: close_link then skips its all-zero setpoint
                driver, cf.link = cf.link, None
                await _in_daemon_thread(driver.close, what="closing the radio driver", timeout_s=CLOSE_TIMEOUT_S)
            # close_link joins cflib's receive thread (about 1 s over UDP): keep the loop free, and
            # never let a cflib thread that hangs keep the process from ending (see _in_daemon_thread).
            await _in_daemon_thread(cf.close_link, what="closing cflib", timeout_s=CLOSE_TIMEOUT_S)

    async def __aenter__(self) -> "CrazyflieLink":
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ lost link
    def _packet_seen(self, pk: object) -> None:      # cflib thread
        self._last_rx = time.monotonic()

    @property
    def silent_for_s(self) -> float:
        """Seconds since the drone last sent anything (logs at 50 Hz, echo pings at 10 Hz)."""
        return time.monotonic() - self._last_rx

    async def _watch_link(self) -> None:
        period = min(0.05, self._lost_after_s / 4)
        while True:
            await asyncio.sleep(period)
            if self.silent_for_s > self._lost_after_s:
                self._lost(f"nothing from the drone for {self.silent_for_s:.2f} s")
                return

    def _lost(self, reason: str) -> None:           # loop thread
        if self.link_lost or not self._connected:
            return
        self.link_lost, self.link_lost_reason = True, reason
        log.warning("link to %s lost: %s", self.uri, reason)
        if self._on_link_lost is not None:
            self._on_link_lost(reason)

    # ------------------------------------------------------------------ telemetry
    def _log_names(self) -> set[str]:
        toc = self._cf.log.toc.toc if self._cf is not None and self._cf.log.toc else {}
        return {f"{g}.{n}" for g, names in toc.items() for n in names}

    def _start_telemetry(self) -> None:
        from cflib.crazyflie.log import LogConfig

        available = self._log_names()
        blocks = [("lander_state", STATE_VARIABLES, self._state_period_ms, self._on_state),
                  ("lander_status", STATUS_VARIABLES, self._status_period_ms, self._on_status)]
        if self._motor_period_ms:
            motors = MOTOR_VARIABLES + ((THRUST_VARIABLE,) if self._report_thrust else ())
            blocks.append(("lander_motors", motors, self._motor_period_ms, self._on_motors))
        for name, variables, period, handler in blocks:
            if name == "lander_motors" and not self._report_thrust \
                    and not all(v in available for v, _ in variables[:4]):
                log.warning("the drone has no motor.m1..m4 log variables; the flight log will have no "
                            "motors.csv (lander-hil identify needs it)")
                continue
            lc = LogConfig(name=name, period_in_ms=period)
            for var, fetch in variables:
                if var in available:
                    lc.add_variable(var, fetch)
                else:
                    log.warning("the drone has no log variable %s; telemetry will lack it", var)
            if not lc.variables:
                continue
            lc.data_received_cb.add_callback(self._bridge(handler))
            self._cf.log.add_config(lc)
            lc.start()
            self._log_configs.append(lc)

    def _bridge(self, handler: Callable[[int, dict, float], None]) -> Callable:
        loop = self._loop

        def on_data(timestamp: int, data: dict, _lc: object) -> None:      # cflib thread
            loop.call_soon_threadsafe(handler, timestamp, dict(data), time.monotonic())
        return on_data

    def _on_state(self, stamp: int, d: dict, t: float) -> None:
        tel = self.telemetry
        if "stateEstimate.x" in d:
            tel.position = Vec3(d["stateEstimate.x"], d.get("stateEstimate.y", math.nan),
                                d.get("stateEstimate.z", math.nan))
        if "stateEstimate.vx" in d:
            tel.velocity = Vec3(d["stateEstimate.vx"], d.get("stateEstimate.vy", math.nan),
                                d.get("stateEstimate.vz", math.nan))
        tel.estimate_t, tel.drone_time_ms = t, stamp

    def _on_motors(self, stamp: int, d: dict, t: float) -> None:
        if THRUST_VARIABLE[0] in d:
            self.telemetry.thrust, self.telemetry.thrust_t = float(d[THRUST_VARIABLE[0]]), t
        self.motor_samples.append(MotorSample(
            int(stamp), t, int(d.get("motor.m1", 0)), int(d.get("motor.m2", 0)), int(d.get("motor.m3", 0)),
            int(d.get("motor.m4", 0)), float(d.get("pm.vbat", math.nan))))

    def drain_motor_samples(self) -> list[MotorSample]:
        """The motor samples received since the last call, oldest first."""
        out = list(self.motor_samples)
        self.motor_samples.clear()
        return out

    def _on_status(self, stamp: int, d: dict, t: float) -> None:
        tel = self.telemetry
        if "pm.vbat" in d:
            tel.battery_v, tel.battery_t = float(d["pm.vbat"]), t
        if "pm.state" in d:
            tel.pm_state = int(d["pm.state"])
        if "supervisor.info" in d:
            tel.supervisor_info, tel.supervisor_t = int(d["supervisor.info"]), t
        if "stabilizer.roll" in d:
            tel.attitude_deg = Vec3(d["stabilizer.roll"], d.get("stabilizer.pitch", math.nan),
                                    d.get("stabilizer.yaw", math.nan))
        tel.drone_time_ms = stamp

    # ------------------------------------------------------------------ params
    def _require(self):
        if self._cf is None or not self._connected:
            raise LinkError(f"not connected to {self.uri}")
        if self.link_lost:
            raise LinkError(f"link to {self.uri} lost: {self.link_lost_reason}")
        return self._cf

    def param_names(self) -> list[str]:
        """Every parameter the drone's TOC lists, as group.name, in TOC order."""
        cf = self._require()
        return [f"{g}.{n}" for g, names in cf.param.toc.toc.items() for n in names]

    def param_values(self) -> dict[str, str]:
        """Every parameter's latest value as cflib holds it (strings, as cflib stores them)."""
        cf = self._require()
        return {f"{g}.{n}": v for g, names in cf.param.values.items() for n, v in names.items()}

    async def _write_param(self, name: str, value: float | int, timeout_s: float) -> str:
        """Write one param and return the value the drone echoed back (string)."""
        cf = self._require()
        loop = asyncio.get_running_loop()
        echoed: asyncio.Future = loop.create_future()
        group, short = name.split(".", 1)

        def on_update(complete_name: str, value_s: str) -> None:       # cflib thread
            loop.call_soon_threadsafe(lambda: echoed.done() or echoed.set_result(value_s))

        cf.param.add_update_callback(group=group, name=short, cb=on_update)
        try:
            await loop.run_in_executor(None, cf.param.set_value, name, str(value))
            return await asyncio.wait_for(echoed, timeout_s)
        except asyncio.TimeoutError:
            raise LinkError(f"the drone did not confirm {name}={value} within {timeout_s:g} s") from None
        finally:
            cf.param.remove_update_callback(group=group, name=short, cb=on_update)

    async def apply_params(self, values: Mapping[str, float], *,
                           timeout_s: float = 2.0) -> dict[str, str]:
        """Validate the whole set, then write each value and verify the drone's read-back.

        Nothing is written if any name is unknown (to our table or to this drone) or any value
        has the wrong type or range; the error names every problem and the closest real names.
        Returns the drone's read-back of each name (the strings it echoed), for the flight log.
        """
        checked = check_set(values)                          # ParamError before any write
        on_drone = self.param_names()
        missing = [n for n in checked if n not in on_drone]
        if missing:
            hints = []
            for n in missing:
                close = difflib.get_close_matches(n, on_drone, n=3, cutoff=0.6)
                hints.append(f"{n!r} is not on this drone" +
                             (f" (closest: {', '.join(close)})" if close else ""))
            raise ParamError("; ".join(hints))
        problems = []
        read_back: dict[str, str] = {}
        for name, value in checked.items():
            echoed = read_back[name] = await self._write_param(name, value, timeout_s)
            if not _same_on_the_wire(lookup(name).type, value, echoed):
                problems.append(f"{name}: wrote {value!r}, the drone kept {echoed}")
        if problems:
            raise ParamError("read-back verification failed: " + "; ".join(problems))
        return read_back

    # ------------------------------------------------------------------ drone state
    def logs_variable(self, name: str) -> bool:
        """Whether the drone's log TOC has `name` (older firmware has no supervisor.info)."""
        return self._cf is not None and name in self._log_names()

    async def wait_for_supervisor(self, timeout_s: float = 2.0) -> int | None:
        """The drone's `supervisor.info` from the telemetry block, waiting for its first sample.

        None if this firmware logs no supervisor.info; LinkError if it does but nothing came.
        """
        self._require()
        if not self.logs_variable("supervisor.info"):
            return None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while self.telemetry.supervisor_t is None:
            if loop.time() >= deadline:
                raise LinkError(f"the drone at {self.uri} sent no supervisor state within "
                                f"{timeout_s:g} s")
            await asyncio.sleep(0.02)
        return self.telemetry.supervisor_info

    # ------------------------------------------------------------------ estimator
    async def reset_estimator(self, timeout_s: float = 5.0, *, variance_threshold_m2: float = 1e-3,
                              samples_needed: int = 5, period_ms: int = 50) -> None:
        """Reset the Kalman filter and wait until its position variances settle below a bound.

        The filter converges only while it gets positions (extpose, or the simulator's mocap),
        so start streaming the pose before calling this.
        """
        from cflib.crazyflie.log import LogConfig

        cf = self._require()
        missing = [v for v in KALMAN_VARIANCES if v not in self._log_names()]
        if missing:
            raise LinkError(f"the drone logs no {', '.join(missing)}: is the Kalman estimator "
                            "built in and selected (stabilizer.estimator=2)?")
        loop = asyncio.get_running_loop()
        samples: asyncio.Queue = asyncio.Queue()
        lc = LogConfig(name="lander_kalman", period_in_ms=period_ms)
        for v in KALMAN_VARIANCES:
            lc.add_variable(v, "float")
        lc.data_received_cb.add_callback(
            lambda ts, data, _lc: loop.call_soon_threadsafe(samples.put_nowait, dict(data)))
        await self._write_param("kalman.resetEstimation", 1, 2.0)
        await asyncio.sleep(0.1)
        await self._write_param("kalman.resetEstimation", 0, 2.0)
        cf.log.add_config(lc)
        lc.start()
        deadline = loop.time() + timeout_s
        good, last = 0, None
        try:
            while good < samples_needed:
                remaining = deadline - loop.time()
                if remaining <= 0:
                    raise LinkError(
                        f"the estimator did not converge within {timeout_s:g} s (last variances "
                        f"{last}; need all < {variance_threshold_m2:g} m^2): is the pose reaching "
                        "the drone (extpose streaming, mocap bodies visible)?")
                try:
                    data = await asyncio.wait_for(samples.get(), remaining)
                except asyncio.TimeoutError:
                    continue
                last = {k.split(".")[1]: round(v, 6) for k, v in data.items()}
                ok = all(math.isfinite(data[v]) and data[v] < variance_threshold_m2
                         for v in KALMAN_VARIANCES)
                good = good + 1 if ok else 0
        finally:
            try:
                lc.stop()
                lc.delete()
            except Exception:
                pass

    # ------------------------------------------------------------------ streaming
    def _sender(self):
        cf = self._cf
        if cf is None or not self._connected or self.link_lost:
            self.dropped_sends += 1
            return None
        return cf

    def send_extpose(self, position: Vec3, orientation: Quat) -> None:
        """The mocap pose for the onboard estimator (m; quaternion x, y, z, w); call per frame."""
        cf = self._sender()
        if cf is not None:
            cf.extpos.send_extpose(*position, *orientation)

    def send_position_setpoint(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        """An absolute position setpoint (m, world; yaw in degrees); stream it at 100 Hz."""
        cf = self._sender()
        if cf is not None:
            cf.commander.send_position_setpoint(x, y, z, yaw_deg)

    def send_stop(self) -> None:
        """The stop setpoint: motors off now."""
        cf = self._sender()
        if cf is not None:
            cf.commander.send_stop_setpoint()

    def send_notify_setpoint_stop(self) -> None:
        """Hand the commander back to the high-level planner (and off the setpoint watchdog)."""
        cf = self._sender()
        if cf is not None:
            cf.commander.send_notify_setpoint_stop()

    def emergency_stop(self) -> None:
        """Supervisor emergency stop: motors off and the drone locked until rebooted."""
        cf = self._sender()
        if cf is not None:
            cf.supervisor.send_emergency_stop()

    def send_arming_request(self, armed: bool) -> None:
        """Arm or disarm (needed on builds without auto-arm, e.g. the 2.1 Brushless)."""
        cf = self._sender()
        if cf is not None:
            cf.supervisor.send_arming_request(armed)
