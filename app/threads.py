"""Helper threads give way to the follow loop on a busy CPU.

Why (issue 24): on two loaded cores the recorder's writer and frame-encoding threads and the video
encoder took CPU the follow loop was waiting for (recorder on: capture->sent +5 ms at p50 for +0.1 ms
of the loop's own CPU). Linux schedules threads one by one, and a thread may always make itself nicer
(no privilege needed), so each helper lowers its own priority when it starts; the pipeline, the
MAVLink reader and ticker keep the process's. Measured (soak at 30 fps, load 16-19, without -> with):
recorder and video on, 45 s, capture->sent p50 / p99 16.4 / 98.0 -> 16.5 / 43.4 and 12.1 / 36.4 ->
10.9 / 33.0 ms; video only, 20 s, 8.0 / 30.0 -> 8.9 / 27.9 ms: p99 a little lower, p50 within the noise,
and the recorder (0 frames, 0 records) and the video (0 frames) dropped nothing either way.
"""

from __future__ import annotations

import logging
import os
import threading

log = logging.getLogger(__name__)

#: How much nicer than the process a helper thread makes itself (Linux nice steps: each is ~1.25x less CPU
#: weight when cores are contended; nothing changes on an idle core).
HELPER_NICE = 5


def lower_priority(delta: int = HELPER_NICE) -> bool:
    """Make the calling thread `delta` nicer than it is; False where the OS has no per-thread nice."""
    getter, setter = getattr(os, "getpriority", None), getattr(os, "setpriority", None)
    if getter is None or setter is None:
        return False
    try:
        tid = threading.get_native_id()
        setter(os.PRIO_PROCESS, tid, min(19, getter(os.PRIO_PROCESS, tid) + delta))
    except OSError as exc:
        log.debug("thread priority unchanged: %s", exc)
        return False
    return True
