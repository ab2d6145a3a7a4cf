"""Per-stage timing of trackers at 1 and 2 threads, with the app's Kalman smoother as the "smoothing" stage.

This is `tracker.bench` (decode, the tracker's own stages, the whole update) plus the one stage the
tracker package cannot know about: the smoother that turns each box into bearing and elevation. All
trackers run in one process on the same decoded frames, so ratios between them hold while the
machine's load drifts. Nothing here asserts a time: benchmarks are not tests.
"""

from __future__ import annotations

import argparse

from app.config import SmootherConfig
from app.smoother import Smoother
from tracker import bench as tracker_bench
from tracker.base import TrackResult

#: The smoother's cost does not depend on the frame size; it only needs one to normalise boxes.
NOMINAL_FRAME_SIZE = (640, 480)


class SmoothingStage:
    """A fresh smoother per clip (capture times restart at each clip), fed every tracker result."""

    def __init__(self) -> None:
        self._smoother = Smoother(SmootherConfig())
        self._t_last = float("-inf")

    def __call__(self, result: TrackResult, t_capture: float) -> None:
        if t_capture <= self._t_last:  # time went back: a new clip
            self._smoother = Smoother(SmootherConfig())
        self._t_last = t_capture
        self._smoother.update(result, NOMINAL_FRAME_SIZE, t_capture, t_capture)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    tracker_bench.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    return tracker_bench.run(args, extra_stages={"smoothing": SmoothingStage()})
