"""Unmodified cflib against the simulated Crazyflie (SimRig + CRTP over UDP on loopback).

Every cflib session runs under `bounded`, because cflib has no timeouts over UDP.
"""

from __future__ import annotations

import asyncio
import os
import random
import re
import signal
import socket
import subprocess
import sys
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crtp_harness import SimThread, bounded
from lander_hil.config.flight import load_flight
from lander_hil.protocols.crtp import codec as c
from lander_hil.protocols.crtp.simulated_crazyflie import SimulatedCrazyflie
from lander_hil.sim.firmware import FirmwareEmulator
from lander_hil.sim.rig import SimRig

cflib_crtp = pytest.importorskip("cflib.crtp")
from cflib.crazyflie import Crazyflie  # noqa: E402
from cflib.crazyflie.log import LogConfig  # noqa: E402
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie  # noqa: E402
from cflib.crazyflie.syncLogger import SyncLogger  # noqa: E402

cflib_crtp.init_drivers()

SUP_FLYING, SUP_LOCKED = 1 << 4, 1 << 6


@pytest.fixture
def sim():
    rig = SimRig(load_flight("spl"), 0, airborne_start=False)
    with SimThread(rig) as s:
        yield s
    rig.close()


class StateLog:
    """The position estimate and supervisor bits, kept fresh by a cflib log block."""

    VARS = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "supervisor.info", "pm.vbat")

    def __init__(self, cf: Crazyflie, period_ms: int = 50) -> None:
        self.latest: dict = {}
        self.count = 0
        lc = LogConfig("test_state", period_ms)
        for v in self.VARS:
            lc.add_variable(v)
        lc.data_received_cb.add_callback(self._on)
        cf.log.add_config(lc)
        lc.start()
        self._lc = lc

    def _on(self, ts, data, _lc) -> None:
        self.latest, self.count = dict(data), self.count + 1

    @property
    def xyz(self) -> tuple[float, float, float]:
        d = self.latest
        return d["stateEstimate.x"], d["stateEstimate.y"], d["stateEstimate.z"]

    def wait(self, n: int = 2, timeout_s: float = 2.0) -> None:
        start, t0 = self.count, time.monotonic()
        while self.count < start + n and time.monotonic() - t0 < timeout_s:
            time.sleep(0.01)
        assert self.count >= start + n, "log stream stalled"


def near(a, b, tol):
    return all(abs(p - q) <= tol for p, q in zip(a, b))


def test_unmodified_cflib_sets_kalman_resets_takes_off_flies_two_points_and_lands(sim):
    from cflib.utils.reset_estimator import reset_estimator

    def flight():
        with SyncCrazyflie(sim.uri, cf=Crazyflie(rw_cache=None)) as scf:
            cf = scf.cf
            cf.param.set_value("stabilizer.estimator", "2")
            cf.param.set_value("commander.enHighLevel", "1")
            reset_estimator(scf)                              # cflib's own convergence wait
            assert cf.param.get_value("stabilizer.estimator") == "2"
            log = StateLog(cf)
            log.wait()
            x0, y0, _ = log.xyz
            hl = cf.high_level_commander
            hl.takeoff(0.5, 1.5)
            time.sleep(2.0)
            assert near(log.xyz, (x0, y0, 0.5), 0.12), log.xyz
            assert log.latest["supervisor.info"] & SUP_FLYING
            points = [(x0 + 0.5, y0, 0.6), (x0 + 0.5, y0 + 0.5, 0.6)]
            for p in points:
                hl.go_to(*p, 0.0, 2.0)
                time.sleep(2.6)
                assert near(log.xyz, p, 0.12), (p, log.xyz)
            hl.land(0.0, 2.0)
            time.sleep(2.6)
            hl.stop()
            assert log.xyz[2] < 0.06
            return points[-1]
    x, y, _ = bounded(flight, 40, "cflib HL flight")
    truth = sim.call(lambda: sim.rig.world.drone_state().position)
    assert near(truth, (x, y, 0.0), 0.12) and truth[2] < 0.05
    assert sim.sim.crazyflie.stats.internal_errors == 0


def test_position_setpoints_take_off_fly_to_a_point_and_land(sim):
    def flight():
        with SyncCrazyflie(sim.uri, cf=Crazyflie(rw_cache=None)) as scf:
            cf = scf.cf
            log = StateLog(cf)
            log.wait()
            x0, y0, _ = log.xyz
            target = (x0 - 0.4, y0 + 0.3)

            def stream(x, y, z, seconds):
                for _ in range(int(seconds * 50)):
                    cf.commander.send_position_setpoint(x, y, z, 0.0)
                    time.sleep(0.02)
            stream(x0, y0, 0.5, 2.0)
            assert near(log.xyz, (x0, y0, 0.5), 0.1), log.xyz
            stream(*target, 0.5, 2.5)
            assert near(log.xyz, (*target, 0.5), 0.1), log.xyz
            for z in (0.3, 0.15, 0.05):
                stream(*target, z, 0.8)
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop()
            time.sleep(0.5)
            assert log.xyz[2] < 0.06 and near(log.xyz[:2], target, 0.1)
            assert not log.latest["supervisor.info"] & SUP_LOCKED
    bounded(flight, 30, "cflib position-setpoint flight")


def test_setpoint_watchdog_locks_the_drone_when_streaming_stops(sim):
    """Seen through cflib: no setpoint for 2 s while flying (no notify-stop) -> motors off, locked."""
    def flight():
        with SyncCrazyflie(sim.uri, cf=Crazyflie(rw_cache=None)) as scf:
            cf = scf.cf
            log = StateLog(cf)
            log.wait()
            x0, y0, _ = log.xyz
            for _ in range(100):
                cf.commander.send_position_setpoint(x0, y0, 0.6, 0.0)
                time.sleep(0.02)
            assert log.latest["supervisor.info"] & SUP_FLYING
            t_stop = time.monotonic()
            time.sleep(1.0)                                   # past the 0.5 s level-out
            assert log.xyz[2] > 0.3 and not log.latest["supervisor.info"] & SUP_LOCKED
            while not log.latest["supervisor.info"] & SUP_LOCKED and time.monotonic() - t_stop < 4:
                time.sleep(0.02)
            locked_after = time.monotonic() - t_stop
            assert 1.9 < locked_after < 2.6, locked_after
            time.sleep(1.0)
            assert log.xyz[2] < 0.1                           # it fell
    bounded(flight, 20, "watchdog flight")


def test_params_and_logs_through_synclogger_across_reconnections(sim, tmp_path):
    """Several connections one after another: each sees its own streams from a clean reset;
    the later ones load both TOCs from cflib's cache (distinct CRCs, crtp.md §0.5)."""
    def session(i):
        with SyncCrazyflie(sim.uri, cf=Crazyflie(rw_cache=str(tmp_path))) as scf:
            cf = scf.cf
            cf.param.set_value("posCtlPid.xKp", str(1.0 + i))
            time.sleep(0.1)
            assert float(cf.param.get_value("posCtlPid.xKp")) == pytest.approx(1.0 + i)
            lc = LogConfig("s", 20)
            for v in ("pm.vbat", "supervisor.info", "kalman.varPZ"):
                lc.add_variable(v)
            stamps = []
            with SyncLogger(scf, lc) as logger:
                for ts, data, _ in logger:
                    stamps.append(ts)
                    assert 3.0 < data["pm.vbat"] < 4.3
                    if len(stamps) == 10:
                        break
            gaps = [b - a for a, b in zip(stamps, stamps[1:])]
            assert 15 <= sum(gaps) / len(gaps) <= 25          # ms, the firmware's stamps
    item_requests = []
    for i in range(3):
        before = sim.sim.crazyflie.stats.replies
        bounded(lambda: session(i), 15, f"session {i}")
        item_requests.append(sim.sim.crazyflie.stats.replies - before)
    assert sim.sim.crtp.connections == 3
    assert len(list(tmp_path.glob("*.json"))) == 2
    assert item_requests[1] < item_requests[0] - 60          # no TOC items fetched from cache
    assert sim.call(lambda: sim.rig.firmware.get_param("posCtlPid.xKp")) == pytest.approx(3.0)


def test_cflib_reports_a_lost_link_when_the_simulator_vanishes():
    rig = SimRig(load_flight("spl"), 0, airborne_start=False)
    s = SimThread(rig).__enter__()

    def session():
        cf = Crazyflie(rw_cache=None)
        lost = []
        cf.connection_lost.add_callback(lambda uri, msg: lost.append(time.monotonic()))
        with SyncCrazyflie(s.uri, cf=cf):
            t0 = time.monotonic()
            s.stop()
            while not lost and time.monotonic() - t0 < 3.0:
                time.sleep(0.01)
            assert lost and lost[0] - t0 < 1.0
    try:
        bounded(session, 15, "lost-link session")
    finally:
        s.stop()
        rig.close()


def test_a_vanished_client_mid_flight_leaves_the_watchdog_to_act(sim):
    """A client process that dies sends nothing more (not even cflib's closing setpoint)."""
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.connect(("127.0.0.1", sim.sim.crtp.port))
    x0, y0, _ = sim.call(lambda: sim.rig.world.drone_state().position)
    for _ in range(100):
        client.send(c.encode_position_setpoint(x0, y0, 0.5, 0.0))
        time.sleep(0.02)
    assert sim.call(lambda: sim.rig.world.drone_state().position.z) > 0.3
    client.close()
    time.sleep(3.0)
    bits = sim.call(lambda: int(sim.rig.firmware.log_value("supervisor.info")))
    assert bits & SUP_LOCKED
    assert sim.call(lambda: sim.rig.world.drone_state().position.z) < 0.1
    assert any("disconnected" in line for line in sim.lines)


def test_garbage_over_udp_does_not_stop_the_simulator(sim):
    rnd = random.Random(3)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for _ in range(3000):
        junk.sendto(rnd.randbytes(rnd.randint(0, 60)), ("127.0.0.1", sim.sim.crtp.port))
    junk.close()
    time.sleep(0.3)

    def session():
        with SyncCrazyflie(sim.uri, cf=Crazyflie(rw_cache=None)) as scf:
            scf.wait_for_params()
            return scf.cf.param.get_value("stabilizer.estimator")
    assert bounded(session, 15, "connect after garbage") in ("0", "1", "2", "3")
    stats = sim.sim.crazyflie.stats
    assert stats.internal_errors == 0, stats.last_problem
    assert stats.malformed + stats.unsupported + stats.refused > 100


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=20), st.integers(0, 15), st.integers(0, 3))
def test_fuzzing_against_the_real_firmware_emulator(datagrams, port, channel):
    crazyflie = SimulatedCrazyflie(FirmwareEmulator())
    for i, d in enumerate(datagrams):
        framed = c.build_datagram(port, channel, d[:30], uplink=True) if i % 2 else d
        for reply in crazyflie.receive_datagram(framed, 0.01 * i):
            assert 1 <= len(reply) <= 31
    assert crazyflie.stats.internal_errors == 0, crazyflie.stats.last_problem


def test_lander_hil_sim_command_serves_cflib_and_stops_on_sigterm(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "lander_hil", "sim", "--port", "0",
                             "--vrpn-port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        uri, banner = None, []
        t0 = time.monotonic()
        while uri is None and time.monotonic() - t0 < 30:
            line = proc.stdout.readline()
            if not line:
                break
            banner.append(line)
            m = re.search(r"Crazyflie : (udp://127\.0\.0\.1:\d+)", line)
            uri = m.group(1) if m else None
        assert uri, "".join(banner)
        line = proc.stdout.readline()
        banner.append(line)
        vrpn = re.search(r"VRPN mocap: (vrpn://127\.0\.0\.1:\d+)", line)
        assert vrpn, "".join(banner)

        async def mocap_bodies():
            from lander_hil.mocap import open_mocap
            seen = set()
            async with open_mocap(vrpn.group(1), ["cf1", "pad"]) as src:
                async for sample in src:
                    seen.add(sample.body)
                    if len(seen) == 2:
                        return seen
        assert asyncio.run(asyncio.wait_for(mocap_bodies(), 10)) == {"cf1", "pad"}

        def session():
            with SyncCrazyflie(uri, cf=Crazyflie(rw_cache=None)) as scf:
                return scf.cf.param.get_value("stabilizer.controller")
        assert bounded(session, 15, "cflib against lander-hil sim") == "0"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out
        assert "connected (connection 1)" in out and "stopped after" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_emergency_stop_watchdog_through_cflib(sim):
    """After one supervisor watchdog ping, silence for over 1 s emergency-stops (locks) the drone."""
    def session():
        with SyncCrazyflie(sim.uri, cf=Crazyflie(rw_cache=None)) as scf:
            sup = scf.cf.supervisor
            assert not sup.is_locked
            for _ in range(5):
                sup.send_emergency_stop_watchdog()
                time.sleep(0.3)
            assert not sup.is_locked
            time.sleep(1.5)
            return sup.is_locked
    assert bounded(session, 15, "emergency-stop watchdog") is True


def test_simulator_publishes_each_mocap_frame_on_the_rigs_clock():
    """With an externally-driven VRPN server, frames go out when the rig produces them: steady at
    the mocap rate, each at its wall time (capture + latency on the rig's clock), none skipped."""
    from lander_hil.lab.crtp_server import RealTimeSimulator

    flight = load_flight("spl")
    period = 1.0 / flight.mocap.rate_hz

    class Recorder:
        rate_hz = None

        def __init__(self, bodies):
            self.bodies, self.sent = bodies, []

        async def start(self):
            pass

        async def close(self):
            pass

        def publish(self, poses=None):
            self.sent.append((time.monotonic(), rig.t, dict(self.bodies() if poses is None else poses)))

    recorders = []

    def factory(bodies):
        recorders.append(Recorder(bodies))
        return recorders[-1]

    async def main():
        sim = RealTimeSimulator(rig, crtp_port=0, vrpn_factory=factory)
        await sim.start()
        task = asyncio.create_task(sim.run())
        await asyncio.sleep(1.5)
        sim.stop()
        await task
        return sim

    with SimRig(flight, 0, airborne_start=False, estimator_source="extpose") as rig:
        sim = asyncio.run(main())
    sent = recorders[0].sent
    assert sim.frames_published == len(sent) >= 100
    assert all(set(p) == {flight.mocap.drone_body, flight.mocap.pad_body} for _, _, p in sent[1:])
    sim_times = [t for _, t, _ in sent[1:]]
    steps = [b - a for a, b in zip(sim_times, sim_times[1:])]
    assert all(abs(s - period) < 1e-6 for s in steps), steps        # every frame, one a period
    # wall time of each publish against its sim time: steady, nine frames in ten within half a
    # period of the median (a client sees one frame a period, never two folded together; a timed
    # bound tighter than that would test the machine's load, not the simulator)
    offsets = sorted(w - t for w, t, _ in sent[1:])
    spread = offsets[int(0.9 * len(offsets))] - offsets[len(offsets) // 2]
    assert spread < 0.5 * period, spread
