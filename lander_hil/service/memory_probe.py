"""A diagnostic for memory growth in a long flight: the Python heap against the process RSS.

Off unless the environment asks for it::

    LANDER_HIL_MEMPROBE=30 lander-hil fly --dry-run ...          # a line every 30 s, cheap
    LANDER_HIL_MEMPROBE=30 LANDER_HIL_MEMPROBE_TRACE=1 ...       # + tracemalloc: where it grew

Each sample appends a line to `<log dir>/memprobe.txt`: flight time, RSS, the blocks Python's
allocator holds (`sys.getallocatedblocks`), the objects the garbage collector tracks, and the C
heap in use (glibc `mallinfo2`: Python's large objects, numpy buffers, and native libraries such
as rerun's SDK all allocate there).  RSS growing while the Python figures stay flat means native
growth.  With tracemalloc on, each sample also lists the allocation sites that grew most since the
first sample; tracemalloc slows every allocation, so on a loaded machine such a flight can miss
cycles and even trip the mocap-stale safety: never quote its timing figures.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
import tracemalloc
from pathlib import Path

ENV_VAR = "LANDER_HIL_MEMPROBE"
TRACE_ENV_VAR = "LANDER_HIL_MEMPROBE_TRACE"
#: Stack depth recorded per allocation with tracemalloc (more is slower).
FRAMES = 3
TOP = 12


def rss_mib(pid: int | str = "self") -> float | None:
    """Resident set size of a process (MiB), from /proc; None where there is no /proc."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                 "fsmblks", "uordblks", "fordblks", "keepcost")]


def _mallinfo2() -> ctypes._CFuncPtr | None:  # type: ignore[name-defined]
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        fn = libc.mallinfo2
    except (OSError, AttributeError):
        return None
    fn.restype = _MallInfo2
    return fn


def c_heap_in_use_mib(_fn=_mallinfo2()) -> float | None:  # noqa: ANN001, B008 - resolved once
    """Bytes in use in the C heap, malloc'd and mmap'd (MiB); None without glibc >= 2.33."""
    if _fn is None:
        return None
    info = _fn()
    return (info.uordblks + info.hblkhd) / 2**20


class MemoryProbe:
    """Periodic memory samples; `poll(now)` once per tick (cheap when no sample is due)."""

    def __init__(self, out: Path, period_s: float, *, trace: bool = False) -> None:
        self.out = Path(out)
        self.period_s = max(1.0, float(period_s))
        self.trace = trace
        self._start: float | None = None      # the first poll's `now` (the caller's clock)
        self._next = 0.0
        self._base: tracemalloc.Snapshot | None = None
        self._first: tuple[float, ...] | None = None
        if trace and not tracemalloc.is_tracing():
            tracemalloc.start(FRAMES)
        self._write(f"# memory probe every {self.period_s:g} s"
                    f"{' with tracemalloc' if trace else ''}; MiB; python = sys.getallocatedblocks()"
                    " (blocks), gc = objects the GC tracks, c_heap = glibc mallinfo2 in use\n")

    @classmethod
    def from_env(cls, log_dir: Path) -> "MemoryProbe | None":
        raw = os.environ.get(ENV_VAR, "").strip()
        if not raw:
            return None
        try:
            period = float(raw)
        except ValueError:
            period = 30.0
        return cls(Path(log_dir) / "memprobe.txt", period, trace=bool(os.environ.get(TRACE_ENV_VAR)))

    def _write(self, text: str) -> None:
        with open(self.out, "a", encoding="utf-8") as fh:
            fh.write(text)

    def poll(self, now: float) -> None:
        if self._start is None:
            self._start, self._next = now, now
        if now < self._next:
            return
        self._next += self.period_s
        self.sample(now)

    def sample(self, now: float) -> None:
        rss = rss_mib() or 0.0
        heap = c_heap_in_use_mib()
        blocks = sys.getallocatedblocks()
        objs = len(gc.get_objects())
        figures = (rss, heap if heap is not None else 0.0, float(blocks), float(objs))
        t = now - (self._start if self._start is not None else now)
        line = (f"t {t:8.1f} s  RSS {rss:7.1f}  c_heap "
                + (f"{heap:7.1f}" if heap is not None else "    n/a") + f"  python {blocks:9d}  gc {objs:8d}")
        if self._first is None:
            self._first = figures
            line += "   (first)"
        else:
            f0 = self._first
            line += (f"   since first: RSS {rss - f0[0]:+.1f}, c_heap {figures[1] - f0[1]:+.1f}, "
                     f"python {blocks - f0[2]:+.0f}, gc {objs - f0[3]:+.0f}")
        lines = [line]
        if self.trace:
            snap = tracemalloc.take_snapshot().filter_traces((
                tracemalloc.Filter(False, tracemalloc.__file__),
                tracemalloc.Filter(False, "<frozen importlib._bootstrap>")))
            traced, _ = tracemalloc.get_traced_memory()
            lines.append(f"    tracemalloc: {traced / 2**20:.2f} MiB traced")
            if self._base is None:
                self._base = snap
            else:
                for st in snap.compare_to(self._base, "traceback")[:TOP]:
                    if st.size_diff <= 0:
                        continue
                    where = " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in st.traceback)
                    lines.append(f"    {st.size_diff / 1024:+9.1f} KiB {st.count_diff:+7d} blocks  {where}")
        self._write("\n".join(lines) + "\n")
