"""Single-object tracking: the tracker protocol, BOBBY2's onnxruntime runtime, peers, datasets, metrics.

This package knows nothing of MAVLink or the vehicle; it turns BGR frames into boxes.
"""

from tracker.base import NullTracker, Tracker, TrackerError, TrackerUnavailable, TrackResult

__all__ = ["NullTracker", "Tracker", "TrackerError", "TrackerUnavailable", "TrackResult"]
