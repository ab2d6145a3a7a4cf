"""Pan-away copies: a clip seen through a narrower camera that turns away from the target and back.

Why: the cut-away copies (tracker/testset.py) make absent frames by splicing in another video, so
the scene jumps, the donor's camera moves and the target returns where the camera left it. On a
drone the usual loss is different: the camera (or the drone's yaw) lags behind, overshoots or turns
away, the target leaves across the edge of the view, the scene goes on moving by, and the target
comes back from the side it left by. The dev split had one such clip (votlt_yamaha). A pan-away copy
makes one from every clip:

- the virtual camera sees a window of `PanPlan.view_fraction` of the frame (its pixels are copied,
  never resampled, so the target keeps its size and sharpness). Half the frame: a target can only
  leave a view of fraction f when it is within f of the frame's edge, so at 0.6 six of the 33 dev
  clips had no room (the target near the middle) and three more left for under 10 frames; at 0.5
  32 of 33 turn away for 14-34 frames (otb_FaceOcc1's face does not fit);
- it follows the target lazily (each frame it closes `follow_gain` of the gap to the target's
  centre), so the target moves in the view as it does under a real gimbal;
- after `turn_fraction` of the clip it turns away, over `ramp_frames`, to the side with the most
  room, far enough that the whole box is out of view where the frame allows (where it does not,
  the frames with enough of the target in view stay present, and a clip left with no absent frame
  is refused); it stays away for `away_frames` (at most `away_fraction` of the clip) and turns back
  over `ramp_frames`;
- a frame is absent when less than `visible_fraction` of the box is inside the view (the box is
  clipped to the view otherwise); the source's own absent frames stay absent. 0.15 follows GOT-10k,
  whose absent frames are cover level 0 and whose level 1 is a sliver of up to 15 %: at 0.5 (until
  25 Dec 2026) four dev clips without room to turn the target fully out (boat1, car16_1,
  uav123_boat5, vot_bag) had up to 24-30 frames labelled absent with a third to a half of the target
  in plain view, and a tracker that kept its box on it was counted as following the scene.

The translation is in whole pixels, so a frame-to-frame registration (phase correlation) recovers
it exactly where a real camera would also rotate, zoom and see parallax: a camera-motion method
that wins here is a candidate, not a proof.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracker.datasets import Sequence

#: Directions the camera can turn (unit steps of the view's centre, in image axes).
DIRECTIONS: dict[str, tuple[int, int]] = {"right": (1, 0), "left": (-1, 0), "down": (0, 1), "up": (0, -1)}
#: Pixels beyond the box's edge the view moves, so no sliver of the target stays in view.
MARGIN_PX = 2.0


class PanError(ValueError):
    """No pan-away copy can be made of this clip; the message says why (target too large, no room)."""


@dataclass(frozen=True)
class PanPlan:
    """How the virtual camera moves (see the module docstring for why each number)."""

    view_fraction: float = 0.5
    follow_gain: float = 0.2
    turn_fraction: float = 0.4
    away_frames: int = 30
    away_fraction: float = 0.2
    ramp_frames: int = 5
    visible_fraction: float = 0.15

    def __post_init__(self) -> None:
        for key in ("view_fraction", "follow_gain", "turn_fraction", "away_fraction", "visible_fraction"):
            value = getattr(self, key)
            if not 0.0 < value <= 1.0 or (key == "turn_fraction" and value >= 1.0):
                raise PanError(f"PanPlan.{key} must be in (0, 1{')' if key == 'turn_fraction' else ']'}, got {value}")
        if self.away_frames < 1 or self.ramp_frames < 1:
            raise PanError(f"PanPlan.away_frames and ramp_frames must be >= 1, got {self.away_frames}, {self.ramp_frames}")


@dataclass(frozen=True)
class PanPath:
    """Where the view is in every frame of one clip and what the target's box is in it.

    `origins` (N, 2) int: the view's top-left corner in source pixels; `view` (w, h); `boxes` (N, 4)
    x, y, w, h in view pixels, NaN rows where absent; `absent` (N,) bool; `turn` the first frame of
    the turn away, `direction` its side and `added` the absent frames it made (the source's own
    absent frames not counted)."""

    name: str
    origins: np.ndarray
    view: tuple[int, int]
    boxes: np.ndarray
    absent: np.ndarray
    turn: int
    direction: str
    added: int


def _held_boxes(seq: Sequence) -> np.ndarray:
    """The target's box per frame, the last known one held through absent frames (from the first)."""
    held = np.empty((len(seq), 4))
    last = seq.boxes[seq.first_present()]
    for i, box in enumerate(seq.boxes):
        if np.all(np.isfinite(box)):
            last = box
        held[i] = last
    return held


def _ramp(n: int, turn: int, ramp: int, hold: int) -> np.ndarray:
    """0 before the turn, rising smoothly (cosine) to 1 over `ramp` frames, 1 for `hold`, back to 0."""
    w = np.zeros(n)
    for i in range(n):
        t = i - turn
        if t < 0:
            continue
        if t < ramp:
            w[i] = 0.5 - 0.5 * math.cos(math.pi * (t + 1) / ramp)
        elif t < ramp + hold:
            w[i] = 1.0
        elif t < 2 * ramp + hold:
            w[i] = 0.5 + 0.5 * math.cos(math.pi * (t - ramp - hold + 1) / ramp)
    return w


def _visible(boxes: np.ndarray, view: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(fraction of each box inside the view, the boxes clipped to it)."""
    x1 = np.clip(boxes[:, 0], 0, view[0])
    y1 = np.clip(boxes[:, 1], 0, view[1])
    x2 = np.clip(boxes[:, 0] + boxes[:, 2], 0, view[0])
    y2 = np.clip(boxes[:, 1] + boxes[:, 3], 0, view[1])
    inside = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    area = np.maximum(boxes[:, 2] * boxes[:, 3], 1e-9)
    return inside / area, np.stack([x1, y1, x2 - x1, y2 - y1], axis=1)


def plan_pan(seq: Sequence, frame_size: tuple[int, int], plan: PanPlan) -> PanPath:
    """The virtual camera's path over `seq` (frames of `frame_size` = (width, height)); PanError when
    the target cannot be taken out of view (too large for the view, or no room in the frame)."""
    W, H = frame_size
    vw, vh = int(round(W * plan.view_fraction)), int(round(H * plan.view_fraction))
    n = len(seq)
    first = seq.first_present()
    turn = max(int(math.floor(plan.turn_fraction * n)), first + 1)
    hold = min(plan.away_frames, int(math.floor(plan.away_fraction * n)))
    if hold < 1 or turn + 2 * plan.ramp_frames + hold > n:
        raise PanError(f"{seq.name}: {n} frames is too short to turn away and back (plan {plan})")
    held = _held_boxes(seq)
    sizes = held[:, 2:]
    centres = held[:, :2] + sizes / 2.0
    if np.any(sizes[first] >= (vw, vh)):
        raise PanError(f"{seq.name}: the target ({sizes[first][0]:.0f}x{sizes[first][1]:.0f} px) does not fit a {vw}x{vh} view")
    lo, hi = np.array([vw / 2.0, vh / 2.0]), np.array([W - vw / 2.0, H - vh / 2.0])

    # The lazy follower: the view's centre closes follow_gain of its gap to the target each frame.
    follow = np.empty((n, 2))
    c = np.clip(centres[first], lo, hi)
    for i in range(n):
        c = np.clip(c + plan.follow_gain * (centres[i] - c), lo, hi)
        follow[i] = c
    # Where the view must be for the box to be out of it, per direction, over the away frames; the side
    # that needs the least clamping wins (ties in DIRECTIONS order).
    away = slice(turn + plan.ramp_frames, turn + plan.ramp_frames + hold)
    reach = np.array([vw, vh]) / 2.0 + sizes / 2.0 + MARGIN_PX
    best: tuple[float, str, np.ndarray] | None = None
    for name, (dx, dy) in DIRECTIONS.items():
        goal = centres + np.array([dx, dy], dtype=float) * reach
        clipped = np.clip(goal, lo, hi)
        short = float(np.abs(goal[away] - clipped[away]).sum())
        if best is None or short < best[0]:
            best = (short, name, clipped)
    assert best is not None
    _, direction, goal = best
    w = _ramp(n, turn, plan.ramp_frames, hold)[:, None]
    path = follow + w * (goal - follow)
    origins = np.rint(path - np.array([vw, vh]) / 2.0).astype(int)
    origins[:, 0] = np.clip(origins[:, 0], 0, W - vw)
    origins[:, 1] = np.clip(origins[:, 1], 0, H - vh)

    boxes = np.asarray(seq.boxes, dtype=float).copy()
    boxes[:, :2] -= origins
    fraction, clipped_boxes = _visible(np.nan_to_num(boxes), (vw, vh))
    absent = np.asarray(seq.absent, dtype=bool) | ~np.all(np.isfinite(boxes), axis=1) | (fraction < plan.visible_fraction)
    out = np.where(absent[:, None], np.nan, clipped_boxes)
    if absent[first]:
        raise PanError(f"{seq.name}: the target is out of view in its first frame")
    added = int((absent & ~np.asarray(seq.absent, dtype=bool)).sum())
    if added < 1:
        raise PanError(f"{seq.name}: the frame has no room to turn the target out of a {vw}x{vh} view")
    return PanPath(seq.name, origins, (vw, vh), out, absent, turn, direction, added)


def view_of(image: np.ndarray, origin: np.ndarray, view: tuple[int, int]) -> np.ndarray:
    """The virtual camera's frame: `view` = (w, h) pixels of `image` from `origin` (x, y), copied."""
    x, y = int(origin[0]), int(origin[1])
    return np.ascontiguousarray(image[y : y + view[1], x : x + view[0]])
