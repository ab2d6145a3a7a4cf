"""Where a frame's time goes in the follow loop: capture -> read -> tracked -> decided -> sent -> sinks.

Why (issue 24): a soak measured capture -> zenoh track message at p50 12.6 / p99 31.7 ms where the
version before the loop's hardening had 4.8 / 7.6 ms, and nothing said whether the load or the code
took the difference. The pipeline marks each stage of every frame cycle on the real monotonic clock
(the clock frames are stamped with in the service) and `LatencyBudget` keeps the last `keep` cycles;
`summary()` gives p50 / p99 / max per stage, `tu3-follow run --latency-json FILE` writes it at stop
and `tu3-follow soak` prints the table.

Stages of one frame cycle (ms, each from the previous mark):
- capture->read: the frame waited in the source (grabber hand-over, the loop's idle poll);
- read->tracked: queued commands applied and the tracker's update;
- tracked->decided: smoother and controller (the proposal);
- decided->sent: the supervisor and the link's send (writer lock, pack, sendto, the tlog hand-off);
- one row per record sink in order (recorder, video hand-over, zenoh track publish);
and the totals capture->sent (cycles that sent a setpoint) and capture->published (after the last sink).
Rows "cpu ..." are the pipeline thread's CPU time over the same stages (`time.thread_time`): where the
wall time of a stage is far above its CPU time, the thread was waiting for a core (a loaded machine), not
computing.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: The marks the pipeline sets on a frame cycle, in order.
MARKS = ("read", "tracked", "decided", "sent")


@dataclass(frozen=True, slots=True)
class StageStats:
    """One stage over the kept cycles, milliseconds."""

    n: int
    p50: float
    p99: float
    max: float

    def to_dict(self) -> dict[str, float]:
        return {"n": self.n, "p50": round(self.p50, 2), "p99": round(self.p99, 2), "max": round(self.max, 2)}


@dataclass(frozen=True, slots=True)
class CycleMarks:
    """The times (monotonic s) one frame cycle reached each stage; `sinks` = (name, end time) in order.
    `sent` is None when the cycle sent no setpoint. `cpu` = the pipeline thread's CPU time (s) at read,
    tracked, decided, sent and after the sinks: wall time minus CPU time is time spent waiting (for a
    core, the GIL, a lock), not computing."""

    t_capture: float
    read: float
    tracked: float
    decided: float
    sent: float | None
    sinks: tuple[tuple[str, float], ...]
    cpu: tuple[float, float, float, float, float] | None = None


def sink_name(sink: object) -> str:
    """A short stable name for a record sink: its class (bound method or callable object) or function."""
    owner = getattr(sink, "__self__", None)
    if owner is not None:  # a bound method: Telemetry.sink -> "Telemetry"
        return type(owner).__name__
    qualname = getattr(sink, "__qualname__", None)
    if isinstance(qualname, str):  # a function or closure: "VideoStream.sink.<locals>.f" -> "VideoStream"
        return qualname.split(".")[0]
    return type(sink).__name__  # a callable object: "FlightRecorder"


class LatencyBudget:
    """The last `keep` frame cycles' stage marks. Thread-safe: the pipeline adds, anyone summarises."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, keep: int = 200_000,
                 cpu_clock: Callable[[], float] | None = time.thread_time) -> None:
        """`clock`: the one frames are stamped with; `cpu_clock`: the calling thread's CPU time (None: off)."""
        self.clock = clock
        self.cpu_clock = cpu_clock
        self._cycles: deque[CycleMarks] = deque(maxlen=keep)
        self._lock = threading.Lock()

    def add(self, marks: CycleMarks) -> None:
        with self._lock:
            self._cycles.append(marks)

    def __len__(self) -> int:
        with self._lock:
            return len(self._cycles)

    def summary(self) -> dict[str, dict[str, float]]:
        """Stage name -> StageStats.to_dict(), over the cycles that sent a setpoint (the follow's path;
        rows with a "(all frames)" suffix cover every frame cycle)."""
        with self._lock:
            cycles = list(self._cycles)
        rows: dict[str, list[float]] = {}

        def put(name: str, value: float) -> None:
            if math.isfinite(value):
                rows.setdefault(name, []).append(value * 1e3)

        for c in cycles:
            put("capture->published (all frames)", (c.sinks[-1][1] if c.sinks else c.decided) - c.t_capture)
            if c.sent is None:
                continue
            put("capture->read", c.read - c.t_capture)
            put("read->tracked", c.tracked - c.read)
            put("tracked->decided", c.decided - c.tracked)
            put("decided->sent", c.sent - c.decided)
            previous = c.sent
            for name, t in c.sinks:
                put(f"sink {name}", t - previous)
                previous = t
            put("capture->sent", c.sent - c.t_capture)
            put("capture->published", previous - c.t_capture)
            if c.cpu is not None:
                r, tr, d, se, end = c.cpu
                put("cpu read->tracked", tr - r)
                put("cpu tracked->decided", d - tr)
                put("cpu decided->sent", se - d)
                put("cpu sinks", end - se)
                put("cpu read->sent", se - r)
        return {name: _stats(values).to_dict() for name, values in rows.items()}


def _stats(values: list[float]) -> StageStats:
    a = np.asarray(values, dtype=float)
    return StageStats(int(a.size), float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max()))
