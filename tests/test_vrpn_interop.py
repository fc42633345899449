"""Interop with an independent VRPN client: libmotioncapture (PyPI `motioncapture`, VRPN 07.38 in C++).

The C++ client runs in a subprocess with a timeout, so a hang in it cannot stall the suite.  Our
server sends a known sequence of poses; every pose the client reports must be one we sent (to
float32 precision: libmotioncapture stores Eigen floats), at about 100 Hz.
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time

import pytest

from lander_hil.types import Pose, Quat, Vec3, quat_from_euler
from lander_hil.lab.vrpn_server import VrpnServer

motioncapture = pytest.importorskip("motioncapture")

#: Longer than the 3 s after which a stock client complains about unanswered pings.
CLIENT_SECONDS = 3.5

CHILD = r"""
import json, sys, time
import motioncapture
mc = motioncapture.connect("vrpn", {"hostname": sys.argv[1]})
seconds = float(sys.argv[2])
frames = {}
t0 = time.monotonic()
while time.monotonic() - t0 < seconds:
    mc.waitForNextFrame()
    for name, body in mc.rigidBodies.items():
        q = body.rotation
        frames.setdefault(name, []).append([*map(float, body.position), q.x, q.y, q.z, q.w])
print(json.dumps({"seconds": time.monotonic() - t0, "frames": frames}))
"""


class Sequence:
    """cf1 steps along a helix with a turning yaw each cycle; the pad is fixed but tilted."""

    def __init__(self) -> None:
        self.k = 0
        self.sent: list[tuple[float, ...]] = []

    def __call__(self) -> dict[str, Pose]:
        self.k += 1
        a = self.k * 0.01
        q = quat_from_euler(0.1, -0.2, a % (2 * math.pi) - math.pi)
        cf1 = Pose(0.0, Vec3(0.5 * math.cos(a), 0.5 * math.sin(a), 1.0 + 0.001 * self.k), q)
        self.sent.append((*cf1.position, *cf1.orientation))
        return {"cf1": cf1, "pad": Pose(0.0, Vec3(-0.25, 0.75, 0.5), Quat(0.0, 0.0, -0.7071068, -0.7071068))}


def matches_a_sent_pose(frame: list[float], sent: list[tuple[float, ...]]) -> bool:
    for pose in sent:
        if all(abs(a - b) < 2e-6 for a, b in zip(frame[:3], pose[:3])):
            return all(abs(a - b) < 2e-6 for a, b in zip(frame[3:], pose[3:]))
    return False


@pytest.mark.slow
@pytest.mark.parametrize("host_format", ["127.0.0.1:{port}", "tcp://127.0.0.1:{port}"], ids=["udp-lob", "tcp"])
def test_libmotioncapture_receives_our_trackers_at_100_hz(host_format: str) -> None:
    async def main() -> dict:
        sequence = Sequence()
        async with VrpnServer(sequence, port=0, rate_hz=100.0) as server:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-c", CHILD, host_format.format(port=server.port), str(CLIENT_SECONDS),
                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            try:
                out, err = await asyncio.wait_for(proc.communicate(), CLIENT_SECONDS + 20.0)
            except asyncio.TimeoutError:
                proc.kill()
                await proc.wait()
                raise AssertionError("libmotioncapture client hung") from None
            assert proc.returncode == 0, err.decode(errors="replace")[-2000:]
            # VRPN prints its warnings on stdout: the JSON result is the last line
            text = out.decode(errors="replace")
            result = json.loads(text.strip().splitlines()[-1])
            result["sent"] = sequence.sent
            result["stderr"] = text + err.decode(errors="replace")
            return result

    result = asyncio.run(main())
    frames = result["frames"]
    assert set(frames) == {"cf1", "pad"}, f"bodies seen: {sorted(frames)}; client said: {result['stderr'][-500:]}"
    # libmotioncapture clears its table every call: frames with a body come at the server's rate
    for body in ("cf1", "pad"):
        rate = len(frames[body]) / result["seconds"]
        assert 75.0 <= rate <= 110.0, f"{body}: {rate:.1f} frames/s"
    cf1 = frames["cf1"]
    assert len({tuple(f) for f in cf1}) >= 0.9 * len(cf1), "cf1 pose did not change from frame to frame"
    unmatched = [f for f in cf1 if not matches_a_sent_pose(f, result["sent"])]
    assert not unmatched, f"{len(unmatched)} cf1 frames are not poses we sent, e.g. {unmatched[0]}"
    for f in frames["pad"]:
        assert f == pytest.approx([-0.25, 0.75, 0.5, 0.0, 0.0, -0.7071068, -0.7071068], abs=2e-6)
    assert "No response from server" not in result["stderr"]
