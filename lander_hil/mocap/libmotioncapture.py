"""vicon://, optitrack://, qualisys:// through the `motioncapture` package (libmotioncapture).

libmotioncapture's calls block (`connect`, `waitForNextFrame`), so they run in one worker thread;
poses cross to the event loop with `call_soon_threadsafe`.  libmotioncapture exposes no time
stamp, so `source_time` is None and `latency_s` unknown.  A failed connect is retried with
backoff.  Its quaternion is (w, x, y, z); ours is (x, y, z, w).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any, Sequence

from lander_hil.mocap.source import MocapError, MocapSource

log = logging.getLogger(__name__)

BACKOFF_FIRST_S = 0.5
BACKOFF_MAX_S = 5.0


def _import_motioncapture() -> Any:
    try:
        import motioncapture  # type: ignore[import-not-found]
    except ImportError:
        raise MocapError("the motioncapture package is needed for vicon://, optitrack:// and qualisys://: "
                         "pip install motioncapture") from None
    return motioncapture


class LibMotionCaptureSource(MocapSource):
    """`kind` is a libmotioncapture type ('vicon', 'optitrack', 'qualisys', also 'vrpn')."""

    def __init__(self, kind: str, host: str, port: int | None, bodies: Sequence[str], *,
                 extra_config: dict[str, str] | None = None, **options: object) -> None:
        super().__init__(bodies, **options)  # type: ignore[arg-type]
        self.kind = kind
        self.config: dict[str, str] = {"hostname": host}
        if port is not None:
            if kind == "qualisys":
                self.config["port"] = str(port)
            else:
                self.config["hostname"] = f"{host}:{port}"
        self.config.update(extra_config or {})
        self.frames = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _worker(self, loop: asyncio.AbstractEventLoop) -> None:
        mc_module = _import_motioncapture()
        delay = BACKOFF_FIRST_S
        while not self._stop.is_set():
            try:
                mc = mc_module.connect(self.kind, self.config)
                delay = BACKOFF_FIRST_S
                while not self._stop.is_set():
                    mc.waitForNextFrame()
                    received_at = time.monotonic()
                    frame = []
                    for name, body in mc.rigidBodies.items():
                        q = body.rotation
                        frame.append((name, tuple(float(v) for v in body.position), (q.x, q.y, q.z, q.w)))
                    if frame:
                        loop.call_soon_threadsafe(self._on_frame, frame, received_at)
            except RuntimeError as exc:  # libmotioncapture raises RuntimeError for connection problems
                if self._stop.is_set():
                    return
                log.warning("%s mocap at %s: %s; retrying in %.1f s", self.kind, self.config["hostname"], exc, delay)
                self._stop.wait(delay)
                delay = min(BACKOFF_MAX_S, delay * 2)

    def _on_frame(self, frame: list[tuple[str, tuple[float, ...], tuple[float, ...]]], received_at: float) -> None:
        self.frames += 1
        for name, position, orientation in frame:
            self._announce(name)
            self._deliver(name, position, orientation, received_at=received_at)

    async def _run(self) -> None:
        _import_motioncapture()  # fail now, with the install hint, rather than in the thread
        loop = asyncio.get_running_loop()
        self._thread = threading.Thread(target=self._worker, args=(loop,), daemon=True,
                                        name=f"motioncapture {self.kind}")
        self._thread.start()
        try:
            await asyncio.Event().wait()
        finally:
            self._stop.set()
            thread = self._thread
            # waitForNextFrame returns within a frame normally; a dead system may block it, so
            # the daemon thread is left behind after a short wait rather than hanging shutdown
            await asyncio.get_running_loop().run_in_executor(None, thread.join, 1.0)
