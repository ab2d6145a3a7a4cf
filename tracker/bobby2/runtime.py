"""The BOBBY2 tracker on onnxruntime: what runs on the drone.

Per tracked frame: one square search crop (one `cv2.warpAffine` into a reused buffer), one copy into
a reused float32 NCHW buffer, one run of the track graph with the exemplar buffer, and numpy
post-processing. The exemplar graph runs at init, when the buffer is refreshed (every ξ tracked
frames, confident frames only) and, for the identity check, on the reported box every `id_every`-th
tracked frame. Dropped frames (every η-th, or adaptively after a frame that
overran its time budget) run nothing and return the constant-velocity prediction.

When objectness falls below the presence threshold while the target is tracked, the same frame is
looked at once more through the wide graph (`WideLook`: the track graph at a larger crop, same weights),
and only if that finds nothing with the target's colours is the target reported absent (box = last
belief).
While tracked, a patch model independent of the network (`PatchModel`, TLD's nearest-neighbour
object model) judges every reported box; five frames in a row nearer the surround than the target end
the track there (the box slid onto the scene or a look-alike as the target left the view). The
identity check (`IdentityCheck`, `id_check`) doubts a box the same way when the exemplar graph, run
on it, finds its central features unlike the operator's view (the box moved onto another walker).
After `redetect_patience` lost frames the search crop widens by `redetect_growth` per lost frame, up
to the square that covers the whole frame, or, when the target would shrink below
`redetect_min_target_px` in such a crop, up to that size and then scanning the frame one window
position per frame; the window never grows past, and the scan never visits, places the target cannot
have reached yet. A detection above the (re-lock) threshold is only a candidate: `RelockGate`
re-locks when it lies where the target could have gone, looks like the target's buffered views (a
bar calibrated from the tracker's own history) and was seen on `relock_confirm` consecutive frames
in one place; a sighting in a wide window is first looked at again at half that window, down to the
normal one. Until the gate passes the target is reported absent (with the candidate's box).

This module imports onnxruntime, numpy and OpenCV only: never torch.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from tracker.base import Box, TrackerError, TrackerUnavailable, TrackResult, check_box, check_frame
from tracker.bobby2.buffer import ExemplarBuffer
from tracker.bobby2.colour import ColourModel
from tracker.bobby2.identity import IdentityCheck, cosine
from tracker.bobby2.params import Bobby2Params
from tracker.bobby2.patches import PatchModel, patch_of
from tracker.bobby2.postprocess import MapDecoder, Proposal, decode_box
from tracker.crop import box_from_crop, context_side, crop_square
from tracker.model_io import METADATA_KEY, ModelSpec, model_paths, wide_path

log = logging.getLogger(__name__)

EXPORT_HINT = (
    "train and export it with `tu3-follow train --config pi ...` then "
    "`tu3-follow export --checkpoint runs/pi/best.pt --out tracker/models/bobby2_pi --int8 --calib ../shared/data/sot`"
)


class ModelFileError(TrackerError):
    """A BOBBY2 ONNX file is malformed or breaks the contract of tracker/model_io.py; the message names it."""


def session_options(threads: int) -> ort.SessionOptions:
    """The project's onnxruntime options: `threads` intra-op threads, sequential, no spinning."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Spinning threads steal the core from the grabber and the other session (FACTS.md).
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.log_severity_level = 3
    return so


def _open_session(path: Path, threads: int) -> ort.InferenceSession:
    if not path.is_file():
        raise TrackerUnavailable(f"BOBBY2 model file {path} is missing; {EXPORT_HINT}")
    try:
        return ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors for a broken file
        raise ModelFileError(f"{path}: onnxruntime cannot load it: {exc}") from exc


def _read_spec(session: ort.InferenceSession, path: Path) -> ModelSpec:
    meta = session.get_modelmeta().custom_metadata_map
    if METADATA_KEY not in meta:
        raise ModelFileError(f"{path}: no metadata_props[{METADATA_KEY!r}] (ModelSpec JSON); re-export the model")
    try:
        return ModelSpec.from_json(meta[METADATA_KEY])
    except (ValueError, TypeError, KeyError) as exc:
        raise ModelFileError(f"{path}: metadata_props[{METADATA_KEY!r}] is not a valid ModelSpec: {exc}") from exc


def _check_io(session: ort.InferenceSession, path: Path, inputs: dict[str, tuple[int, ...]], outputs: set[str]) -> None:
    have = {i.name: i.shape for i in session.get_inputs()}
    for name, shape in inputs.items():
        if name not in have:
            raise ModelFileError(f"{path}: missing input {name!r} (has {sorted(have)})")
        got = have[name]
        if len(got) != len(shape) or any(isinstance(g, int) and g != s for g, s in zip(got, shape, strict=False)):
            raise ModelFileError(f"{path}: input {name!r} has shape {got}, the model spec says {list(shape)}")
    out = {o.name for o in session.get_outputs()}
    if not outputs <= out:
        raise ModelFileError(f"{path}: missing outputs {sorted(outputs - out)} (has {sorted(out)})")


class CropInput:
    """A square crop of the frame and the float32 NCHW tensor a graph takes, in buffers made once and
    reused on every frame (the exemplar crop, the search crop and the wide look's each own one).

    HWC -> CHW goes through uint8 planes (cv2.split) then one contiguous cast: ~2.5x faster than
    casting a transposed view (measured 0.19 vs 0.53 ms for a 255 crop)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.crop = np.empty((size, size, 3), np.uint8)
        self._chw = np.empty((3, size, size), np.uint8)
        self._planes = [self._chw[c] for c in range(3)]
        self.tensor = np.empty((1, 3, size, size), np.float32)

    def cut(self, frame: np.ndarray, center: tuple[float, float], side: float, pad: tuple[float, float, float]) -> float:
        """Crop the `side`-px square at `center` (padded with `pad`) into `crop`; returns the scale,
        crop pixels per frame pixel."""
        _, scale = crop_square(frame, center, side, self.size, pad, out=self.crop)
        return scale

    def to_tensor(self) -> np.ndarray:
        """`crop` as the graph's [1, 3, size, size] float32 input (BGR 0..255, as the model was exported)."""
        cv2.split(self.crop, self._planes)
        np.copyto(self.tensor[0], self._chw, casting="unsafe")
        return self.tensor


def objectness_of(output: np.ndarray, name: str) -> float:
    """The graph's objectness output as a number in 0..1; a non-finite one is 0 (target absent), with a warning."""
    obj = float(np.asarray(output).reshape(-1)[0])
    if not math.isfinite(obj):
        log.warning("%s: objectness is %r; treating the frame as target absent", name, obj)
        return 0.0
    return min(max(obj, 0.0), 1.0)


@dataclass(frozen=True)
class HomeLook:
    """What a home look (`Bobby2Params.home_look`) saw and already judged, for the frame to go on with
    instead of looking and judging again: the crop scale, the track graph's outputs, and with the map
    head the decoded proposal and the candidate's appearance similarity (None when no bar asked for it)."""

    scale: float
    outs: list[np.ndarray]
    prop: Proposal | None
    similarity: float | None


@dataclass(frozen=True)
class GateVerdict:
    """What `RelockGate.check` decided about one candidate detection while the target is lost."""

    accept: bool  # re-lock now
    pending: bool  # passed the checks, waiting for more agreeing detections
    reason: str  # why it was refused or is pending ("" when accepted)


class RelockGate:
    """Decides whether a detection made while the target is lost may re-lock the tracker.

    Objectness cannot tell the target from a twin, so independent checks run, cheapest first:
    1. motion: the candidate must lie within (base + speed * lost time) target sizes of the last
       tracked centre (the target cannot have got further yet);
    colours (when the tracker passes a colour check, `colour_gate`): the candidate must hold the
       operator's target's colours rather than its surround's (tracker/bobby2/colour.py);
    patches (when the tracker passes a patch check, `patch_check`, up to the patience): the candidate
       must be nearer the tracked target's patches than its surround's (tracker/bobby2/patches.py);
    2. appearance: the cosine similarity of its exemplar features with the buffered views of the
       target (slot 0, the operator's, and the refreshed ones; the best counts) must reach
       `relock_appearance` x the `relock_quantile` of the similarities seen between slot 0 and the
       confidently tracked target (jittered init crops, then every refresh). What the buffer holds
       is opaque model features, so the bar's scale comes from the model itself, never a constant;
    3. confirmation: `relock_confirm` consecutive agreeing detections.
    A sighting in a widened or scanning window is coarse: it is only checked for motion and tells
    the next frame where to look closely. A dip (lost no longer than the re-detection patience,
    searched in the normal window) needs only the motion and colour checks.
    Pure logic on numbers (the tracker supplies similarities and colour verdicts), so it is unit-tested
    on its own.
    """

    def __init__(self, params: Bobby2Params) -> None:
        self.params = params
        self._sims: deque[float] = deque(maxlen=params.relock_history)
        self._anchor: tuple[float, float] = (0.0, 0.0)
        self._size = 1.0
        self._candidate: tuple[float, float] | None = None
        self._streak = 0

    # ------------------------------------------------------------ calibration
    def reset(self) -> None:
        """A new sequence: no history, no candidate."""
        self._sims.clear()
        self.miss()

    def calibrate(self, similarity: float) -> None:
        """One similarity between slot 0 and a confidently tracked view of the target."""
        if math.isfinite(similarity):
            self._sims.append(float(similarity))

    @property
    def samples(self) -> int:
        return len(self._sims)

    @property
    def bar(self) -> float | None:
        """The appearance bar now (None: the check is off or nothing calibrated it yet)."""
        p = self.params
        if p.relock_appearance is None or not self._sims:
            return None
        return p.relock_appearance * float(np.quantile(np.asarray(self._sims), p.relock_quantile))

    # ----------------------------------------------------------------- motion
    def lose(self, center: tuple[float, float], size: tuple[float, float]) -> None:
        """The target was just lost at `center` with box size `size` (frame pixels)."""
        self._anchor = (float(center[0]), float(center[1]))
        self._size = max(float(size[0]), float(size[1]), 1.0)
        self.miss()

    def reach(self, lost_frames: int) -> float:
        """Radius (frame pixels) around the last tracked centre where the target may be now."""
        p = self.params
        if p.relock_motion_base is None:
            return math.inf
        return self._size * (p.relock_motion_base + p.relock_growth_per_frame * max(lost_frames, 0))

    def distance(self, center: tuple[float, float]) -> float:
        return math.hypot(center[0] - self._anchor[0], center[1] - self._anchor[1])

    def window_reachable(self, center: tuple[float, float], side: float, lost_frames: int) -> bool:
        """True when a square search window (`center`, `side`) overlaps the plausible disc."""
        r = self.reach(lost_frames)
        if math.isinf(r):
            return True
        half = side / 2.0
        dx = max(abs(self._anchor[0] - center[0]) - half, 0.0)
        dy = max(abs(self._anchor[1] - center[1]) - half, 0.0)
        return math.hypot(dx, dy) <= r

    # ----------------------------------------------------------- confirmation
    @property
    def candidate(self) -> tuple[float, float] | None:
        """Centre of the detection waiting for confirmation (None: no candidate)."""
        return self._candidate

    def miss(self) -> None:
        """A frame without an acceptable detection: confirmation starts over."""
        self._candidate = None
        self._streak = 0

    def check(
        self,
        center: tuple[float, float],
        lost_frames: int,
        similarity: Callable[[], float],
        coarse: bool = False,
        dip: bool = False,
        colours: Callable[[], bool] | None = None,
        patches: Callable[[], bool] | None = None,
    ) -> GateVerdict:
        """Judge one detection above the objectness bar; `similarity()`, `colours()` and `patches()` run
        only when they are needed. `colours()` says whether the candidate holds the target's colours (the
        colour gate, tracker/bobby2/colour.py), `patches()` whether the patch model calls it the target
        (tracker/bobby2/patches.py); a close look (not a coarse sighting) must pass both, dips too.

        A `coarse` detection (from a widened or scanning window, where the target is a few pixels
        and its position rough) is only checked for motion and becomes the place to look at closely
        next frame; it neither counts towards confirmation nor is its appearance judged.
        A `dip` (lost for no longer than the re-detection patience, still searched in the normal
        window at the last position) needs only the motion check: an objectness dip on a hard frame,
        typical of tiny targets, is not a loss, and the normal window holds no far look-alike.
        """
        p = self.params
        d, r = self.distance(center), self.reach(lost_frames)
        if d > r:
            self.miss()
            return GateVerdict(False, False, f"implausible: {d:.0f} px from the last position, "
                               f"reach {r:.0f} px after {lost_frames} lost frames")
        if coarse:
            self._candidate, self._streak = (float(center[0]), float(center[1])), 0
            return GateVerdict(False, True, "seen in a wide window: looking closer")
        if colours is not None and not colours():
            self.miss()
            return GateVerdict(False, False, "colours of the surround, not the target")
        if patches is not None and not patches():
            self.miss()
            return GateVerdict(False, False, "patches: nearer the surround seen while tracking than the target")
        if dip:
            self.miss()
            return GateVerdict(True, False, "")
        bar = self.bar
        if bar is not None:
            sim = similarity()
            if not sim >= bar:
                self.miss()
                return GateVerdict(False, False, f"appearance: similarity {sim:.3f} to the target's views "
                                   f"< bar {bar:.3f} ({len(self._sims)} samples)")
        last = self._candidate
        if self._streak > 0 and last is not None and math.hypot(center[0] - last[0], center[1] - last[1]) <= p.relock_agree * self._size:
            self._streak += 1
        else:
            self._streak = 1
        self._candidate = (float(center[0]), float(center[1]))
        if self._streak >= p.relock_confirm:
            self.miss()
            return GateVerdict(True, False, "")
        return GateVerdict(False, True, f"confirming {self._streak}/{p.relock_confirm}")


#: A search window wider than this many normal windows gives only a coarse sighting.
_COARSE = 1.5


class WideLook:
    """The model's track graph at a larger search crop (``<stem>.wide.onnx``), run on the frame where
    the normal window loses the target: the same weights, the target at the same scale in the crop,
    a window `ratio` times wider. Owns its session, decoder and reused buffers."""

    def __init__(self, path: Path, spec: ModelSpec, params: Bobby2Params) -> None:
        self.path = path
        self.session = _open_session(path, params.threads)
        wide = _read_spec(self.session, path)
        if wide.head != "map" or wide.exemplar_size != spec.exemplar_size or wide.beta != spec.beta or wide.feature_shape != spec.feature_shape:
            raise ModelFileError(f"{path}: not a wide copy of the track graph (its spec: {wide.to_json()})")
        if wide.search_size <= spec.search_size:
            raise ModelFileError(f"{path}: search size {wide.search_size} is not wider than the track graph's {spec.search_size}")
        _check_io(self.session, path, {"x": (1, 3, wide.search_size, wide.search_size),
                                       "zbuf": (1, wide.beta, *wide.feature_shape), "zmask": (1, wide.beta)}, {"obj", "cls", "loc"})
        self.spec = wide
        self.ratio = wide.search_size / spec.search_size
        self.decoder = MapDecoder(wide.score_size, wide.stride, wide.score_offset, params.penalty_k, params.window_influence, params.size_lr)
        self._input = CropInput(wide.search_size)

    def look(
        self, frame: np.ndarray, center: tuple[float, float], side: float, pad: tuple[float, float, float],
        buffer: ExemplarBuffer, size: tuple[float, float],
    ) -> tuple[float, Proposal, float]:
        """(objectness, proposal in wide-crop pixels, crop scale) of a window `ratio` x `side` at `center`."""
        scale = self._input.cut(frame, center, side * self.ratio, pad)
        x = self._input.to_tensor()
        obj, cls, loc = self.session.run(["obj", "cls", "loc"], {"x": x, "zbuf": buffer.zbuf, "zmask": buffer.zmask})
        return objectness_of(obj, self.path.name), self.decoder.decode(cls, loc, size[0] * scale, size[1] * scale), scale


class Bobby2Tracker:
    """BOBBY2 (exemplar buffer + scene objectness) behind the `tracker.base.Tracker` protocol."""

    def __init__(
        self,
        params: Bobby2Params,
        name: str = "bobby2",
        timer: Callable[[], float] = time.perf_counter,
    ) -> None:
        if params.model is None:
            raise TrackerError("Bobby2Params.model (the model stem) is required")
        self.name = name
        self.params = params
        self._timer = timer
        stem = Path(params.model)
        self.exemplar_path, self.track_path = model_paths(stem)
        # Check both files before loading either, so the error names the first missing one.
        for p in (self.exemplar_path, self.track_path):
            if not p.is_file():
                raise TrackerUnavailable(f"BOBBY2 model file {p} is missing; {EXPORT_HINT}")
        self._track = _open_session(self.track_path, params.threads)
        self._exemplar = _open_session(self.exemplar_path, params.threads)
        spec = _read_spec(self._track, self.track_path)
        self.spec = spec
        Z, X = spec.exemplar_size, spec.search_size
        out_names = ["obj", "cls", "loc"] if spec.head == "map" else ["obj", "box"]
        if spec.head not in ("map", "box"):
            raise ModelFileError(f"{self.track_path}: unknown head {spec.head!r} (expected 'map' or 'box')")
        _check_io(self._exemplar, self.exemplar_path, {"z": (1, 3, Z, Z)}, {"zf"})
        _check_io(
            self._track,
            self.track_path,
            {"x": (1, 3, X, X), "zbuf": (1, spec.beta, *spec.feature_shape), "zmask": (1, spec.beta)},
            set(out_names),
        )
        self._out_names = out_names
        beta = params.beta_max if params.beta_max is not None else spec.beta
        if beta > spec.beta:
            raise TrackerError(f"Bobby2Params.beta_max={beta} exceeds the model's beta={spec.beta} ({self.track_path})")
        self.context = params.context_amount if params.context_amount is not None else spec.context_amount
        if params.anchor_slots > beta:
            raise TrackerError(f"Bobby2Params.anchor_slots={params.anchor_slots} exceeds the buffer's {beta} slots ({self.track_path})")
        self.buffer = ExemplarBuffer(spec.beta, spec.feature_shape, xi=params.xi, active=beta, pinned=params.anchor_slots)
        self._decoder = (
            MapDecoder(
                spec.score_size,
                spec.stride,
                spec.score_offset,
                params.penalty_k,
                params.window_influence,
                params.size_lr,
            )
            if spec.head == "map"
            else None
        )
        self._redetect_decoder = (
            MapDecoder(spec.score_size, spec.stride, spec.score_offset, params.penalty_k, 0.0, params.size_lr)
            if spec.head == "map"
            else None
        )
        self._z = CropInput(Z)  # the exemplar crop (init, refresh, re-lock appearance)
        self._x = CropInput(X)  # the search crop
        self.wide: WideLook | None = None
        if params.wide_look and spec.head == "map":
            wpath = wide_path(stem)
            if wpath.is_file():
                self.wide = WideLook(wpath, spec, params)
            else:  # a model exported without one still tracks, as before the wide look
                log.warning("%s: no wide look (%s is missing; make it with "
                            "`python -m tracker.training.resize --model %s --wide`)", name, wpath, stem)
        self.gate = RelockGate(params)
        self.colour = ColourModel(bar_fraction=params.colour_bar_fraction)
        self.patches = PatchModel() if params.patch_check else None
        self.identity = (
            IdentityCheck(params.id_check, params.id_recent)
            if params.patch_check and params.id_check > 0
            else None
        )
        self.last_timings: dict[str, float] = {}
        self._initialised = False
        self._reset_state((0.0, 0.0), (1.0, 1.0), (0.0, 0.0, 0.0))

    # ------------------------------------------------------------------ state
    def _reset_state(self, center: tuple[float, float], size: tuple[float, float], pad: tuple[float, float, float]) -> None:
        self._center = center
        self._size = size
        self._pad = pad
        self._velocity = (0.0, 0.0)
        self._frame = 0  # frames since init; reset per sequence
        self._last_tracked_frame = 0
        self._last_tracked_center = center
        self._drift = 0  # tracked frames in a row the patch model called the box the surround
        self._drift_patches: list[np.ndarray | None] = []  # their patches, negatives if the track ends
        self._id_doubt = False  # the identity check's last verdict (it runs every `id_every` frames)
        self._lost = 0
        self._scan = 0
        self._look_side = 0.0  # side of the next close look at a candidate (0: the normal window)
        self._drops_in_row = 0
        self._refreshed = False
        self._looked_wide = False  # the last tracked frame found the target only through the wide look
        self._last_track_seconds = 0.0
        self._score = 1.0
        self._present = True
        self.search_side = 0.0
        self.search_center = center
        self.last_refusal = ""
        """Why this frame's detection did not make the target present: the re-lock gate's reason, or the
        wide look's colour check; "" when there was none (tracker/absence_causes.py counts them)."""
        self._last_map: tuple[MapDecoder, tuple[float, float], float, int] | None = None

    @property
    def lost_frames(self) -> int:
        """Consecutive tracked frames the target has been absent (0 = locked)."""
        return self._lost

    @property
    def frame_index(self) -> int:
        """Frames since the last init (the init frame is 0)."""
        return self._frame

    def _box(self) -> Box:
        (cx, cy), (w, h) = self._center, self._size
        return (cx - w / 2.0, cy - h / 2.0, w, h)

    def _reported_box(self, W: int, H: int) -> Box:
        """The belief clipped to the frame (the state keeps the unclipped box for the next crop)."""
        return self._clipped(self._box(), W, H)

    @staticmethod
    def _clipped(box: Box, W: int, H: int) -> Box:
        """`box` clipped to the frame; a box (almost) outside keeps its size at the nearest edge."""
        x, y, w, h = box
        x1, y1 = max(x, 0.0), max(y, 0.0)
        x2, y2 = min(x + w, float(W)), min(y + h, float(H))
        if x2 - x1 < 1.0 or y2 - y1 < 1.0:  # belief (almost) outside the frame: keep its size at the edge
            x1, y1 = min(max(x, 0.0), W - 1.0), min(max(y, 0.0), H - 1.0)
            return (x1, y1, max(min(w, W - x1), 1.0), max(min(h, H - y1), 1.0))
        return (x1, y1, x2 - x1, y2 - y1)

    # --------------------------------------------------------------- network
    def exemplar_features(self, frame: np.ndarray, box: Box) -> np.ndarray:
        """Exemplar-graph features [1, C, h, w] of `box` in `frame` (init, refresh, experiments)."""
        x, y, w, h = box
        side = context_side(w, h, self.context)
        self._z.cut(frame, (x + w / 2.0, y + h / 2.0), side, self._pad)
        (zf,) = self._exemplar.run(["zf"], {"z": self._z.to_tensor()})
        return np.asarray(zf, dtype=np.float32)

    # -------------------------------------------------------------- protocol
    def init(self, frame: np.ndarray, box: Box) -> None:
        check_frame(frame)
        x, y, w, h = check_box(box, frame)
        mean = frame.reshape(-1, 3).mean(axis=0)
        # SiamFC/pysot pad with the init frame's mean colour; computing it once keeps the crop cheap.
        self._reset_state((x + w / 2.0, y + h / 2.0), (w, h), (float(mean[0]), float(mean[1]), float(mean[2])))
        jittered = self._jittered_exemplars(frame, (x, y, w, h))
        first = self.exemplar_features(frame, (x, y, w, h))  # last, so the crop buffer shows the init crop
        self.buffer.reset(first)
        self.gate.reset()
        self.colour.fit(frame, (x, y, w, h))
        if self.patches is not None:
            self.patches.fit(frame, (x, y, w, h))
        for zf in jittered:
            self.gate.calibrate(cosine(zf, first))
        if self.identity is not None:
            self.identity.reset(first, jittered)
        self._initialised = True
        log.debug("%s: init at %s, buffer reset", self.name, (x, y, w, h))

    def update(self, frame: np.ndarray) -> TrackResult:
        check_frame(frame)
        if not self._initialised:
            raise TrackerError(f"{self.name}: update() before init()")
        self._frame += 1
        if self._should_drop():
            return self._drop(frame)
        self._drops_in_row = 0
        self._refreshed = False
        return self._track_frame(frame)

    def _jittered_exemplars(self, frame: np.ndarray, box: Box) -> list[np.ndarray]:
        """Features of the init target seen with the misalignment a re-detection has (box shifted by
        a fifth of its size each way): they calibrate the appearance bar before the first refresh."""
        if self.params.relock_appearance is None:
            return []
        x, y, w, h = box
        shifts = ((0.2, 0.0), (-0.2, 0.0), (0.0, 0.2), (0.0, -0.2))
        return [self.exemplar_features(frame, (x + dx * w, y + dy * h, w, h)).copy() for dx, dy in shifts]

    # -------------------------------------------------------------- dropping
    def _should_drop(self) -> bool:
        p = self.params
        if self._lost > 0 or self._drops_in_row >= p.max_consecutive_drops:
            return False  # a lost target needs the network; so does a drifting prediction
        if self._looked_wide:
            return False  # the target just jumped: its last velocity says little, the network must look
        eta = p.drop_interval
        if eta and self._frame % eta == 0:
            return True
        if p.drop_after_refresh and self._refreshed:
            return True
        return p.drop_budget_ms is not None and self._last_track_seconds * 1000.0 > p.drop_budget_ms

    def _drop(self, frame: np.ndarray) -> TrackResult:
        t0 = self._timer()
        H, W = frame.shape[:2]
        vx, vy = self._velocity
        self._center = (min(max(self._center[0] + vx, 0.0), float(W)), min(max(self._center[1] + vy, 0.0), float(H)))
        self._drops_in_row += 1
        self._refreshed = False
        self.last_timings = {"crop": 0.0, "preprocess": 0.0, "inference": 0.0, "postprocess": self._timer() - t0, "buffer": 0.0, "dropped": 1.0}
        return TrackResult(self._reported_box(W, H), self._score, self._present)

    # -------------------------------------------------------------- tracking
    def _search_window(self, W: int, H: int) -> tuple[tuple[float, float], float]:
        """Centre and side (frame pixels) of this frame's search crop."""
        p, spec = self.params, self.spec
        w, h = self._size
        side = self.normal_side
        center = self._center
        if self._lost > 0 and self.gate.candidate is not None:
            # Look again, closer, at the detection being confirmed: half the window it was seen in,
            # down to the normal window (a wide window's peak can be tens of pixels off).
            return self.gate.candidate, max(side, self._look_side)
        steps = min(self._lost - p.redetect_patience, p.redetect_max_steps)
        if self._lost > 0 and steps > 0:
            normal = side
            cover = float(max(W, H))  # the square that sees the whole frame
            # No larger than the square around the plausible disc: looking where the target cannot be
            # yet only shrinks it in the crop (and shows the network more look-alikes).
            disc = 2.0 * self.gate.reach(self._lost) + normal
            wide = min(side * p.redetect_growth**steps, cover, disc)
            cap = max(w, h) * spec.search_size / p.redetect_min_target_px if p.redetect_min_target_px > 0 else math.inf
            side = max(min(wide, cap), normal)
            center = self._inside(center, side, W, H)
            if cap < wide and side < cover:
                # The target would vanish in a window that sees the whole frame: scan the frame with
                # the largest window that still shows it, one position per frame, the last known first.
                # Positions the target cannot have reached yet are skipped.
                reach = [c for c in self._scan_grid(side, W, H) if self.gate.window_reachable(c, side, self._lost)]
                grid = [center, *reach]
                self._scan += 1
                center = grid[self._scan % len(grid)]
        return center, side

    def _home_look(
        self, frame: np.ndarray, center: tuple[float, float], side: float, threshold: float
    ) -> HomeLook | None:
        """The normal window at the last tracked position when the target shows there (objectness >=
        `threshold`) and this frame's planned window is another one; None otherwise."""
        home, normal = self._center, self.normal_side
        if center == home and side == normal:
            return None
        scale = self._x.cut(frame, home, normal, self._pad)
        outs = self._run_track(self._x.to_tensor())
        if objectness_of(outs[0], self.name) < threshold:
            return None
        prop, similarity = None, None
        if self._decoder is not None:
            # Something at home that the re-lock gate would refuse for its colours or its look must
            # not hold the search there while the target goes on elsewhere.
            X = self.spec.search_size
            prop = self._decoder.decode(outs[1], outs[2], self._size[0] * scale, self._size[1] * scale)
            cand = self._at_belief_size(home, prop.cx, prop.cy, X, scale)[2]
            if self.params.colour_gate and not self.colour.check(frame, cand).passed:
                return None
            bar = self.gate.bar
            if bar is not None:
                similarity = self._similarity(self.exemplar_features(frame, cand))
                if not similarity >= bar:
                    return None
        return HomeLook(scale, outs, prop, similarity)

    def objectness_at(self, frame: np.ndarray, center: tuple[float, float], side: float) -> float:
        """Objectness of a search window of `side` at `center`, with the buffer as it is: a look that
        changes no tracking state (it reuses the search crop's buffer, which every update cuts anew).
        What tracker/absence_causes.py asks of a window placed on the ground truth."""
        self._x.cut(frame, center, side, self._pad)
        return objectness_of(self._run_track(self._x.to_tensor())[0], self.name)

    def _run_track(self, xin: np.ndarray) -> list[np.ndarray]:
        """The track graph on search tensor `xin` with the buffer as it is: [obj, cls, loc] (map head)."""
        outs: list[np.ndarray] = self._track.run(self._out_names, {"x": xin, "zbuf": self.buffer.zbuf, "zmask": self.buffer.zmask})
        return outs

    @property
    def normal_side(self) -> float:
        """Side (frame pixels) of the search window around the belief when the target is locked."""
        return context_side(self._size[0], self._size[1], self.context) * self.spec.search_size / self.spec.exemplar_size

    @staticmethod
    def _inside(center: tuple[float, float], side: float, W: int, H: int) -> tuple[float, float]:
        """Shift a widened window inside the frame (no search area wasted on padding); a window
        at least as large as the frame is centred on it and sees all of it."""
        cx = W / 2.0 if side >= W else min(max(center[0], side / 2.0), W - side / 2.0)
        cy = H / 2.0 if side >= H else min(max(center[1], side / 2.0), H - side / 2.0)
        return (cx, cy)

    @staticmethod
    def _scan_grid(side: float, W: int, H: int) -> list[tuple[float, float]]:
        """Window centres covering the frame with windows of `side`, overlapping by a quarter."""

        def axis(length: int) -> list[float]:
            if side >= length:
                return [length / 2.0]
            n = math.ceil((length - side) / (0.75 * side)) + 1
            return [side / 2.0 + k * (length - side) / (n - 1) for k in range(n)]

        return [(x, y) for y in axis(H) for x in axis(W)]

    def _track_frame(self, frame: np.ndarray) -> TrackResult:
        p, spec = self.params, self.spec
        H, W = frame.shape[:2]
        X = spec.search_size
        t0 = self._timer()
        confirming = self._lost > 0 and self.gate.candidate is not None  # window centred on a candidate
        center, side = self._search_window(W, H)
        normal_side = self.normal_side
        relocking = self._lost > 0
        threshold = p.presence_threshold
        if relocking and p.relock_threshold is not None:
            threshold = max(threshold, p.relock_threshold)
        looks_home = (
            p.home_look
            and self._lost > p.redetect_patience
            and (self.colour.informative or not p.home_look_needs_colour)
        )
        home = self._home_look(frame, center, side, threshold) if looks_home else None
        if home is not None:
            center, side, confirming = self._center, normal_side, False
            scale, outs = home.scale, home.outs
            t1 = t2 = self._timer()
        else:
            scale = self._x.cut(frame, center, side, self._pad)
            t1 = self._timer()
            xin = self._x.to_tensor()
            t2 = self._timer()
            outs = self._run_track(xin)
        self.search_center, self.search_side = center, side
        t3 = self._timer()

        obj = objectness_of(outs[0], self.name)
        self.last_refusal = ""
        self._last_map = None
        # window off the last position (a home look is the normal window on it)
        widened = relocking and self._lost > p.redetect_patience and not confirming and home is None
        if self._decoder is not None and self._redetect_decoder is not None:
            # In a widened window the target can be anywhere: no cosine window pulling to the centre.
            decoder = self._redetect_decoder if widened else self._decoder
            if home is not None and home.prop is not None:
                prop = home.prop  # the home look decoded these outputs with the same decoder
            else:
                prop = decoder.decode(outs[1], outs[2], self._size[0] * scale, self._size[1] * scale)
            if not relocking:
                self._last_map = (decoder, center, scale, X)
        else:
            prop = decode_box(outs[1])
        detected = obj >= threshold
        self._looked_wide = False
        if not detected and not relocking and self.wide is not None:
            detected, obj, prop, scale, X, side = self._wide_look(frame, center, side, threshold, obj, prop, scale, X)
            self.search_side = side
            self._looked_wide = detected
        present = detected
        shown: Box | None = None  # a candidate being confirmed is shown (still absent) instead of the belief
        if detected and relocking:
            # The candidate is judged at the belief's size: a widened window's box size is coarse,
            # and the target does not change size while unseen any more than the belief does.
            cx, cy, cand = self._at_belief_size(center, prop.cx, prop.cy, X, scale)
            verdict = self.gate.check(
                (cx, cy),
                self._lost,
                self._similarity_of(frame, cand, home),
                coarse=widened or side > _COARSE * normal_side,
                dip=self._lost <= p.redetect_patience and not confirming,
                colours=(lambda: self.colour.check(frame, cand).passed) if p.colour_gate else None,
                # Past the patience the box let go of is far behind; the target may have changed.
                patches=self._patch_passes(frame, cand) if self._lost <= p.redetect_patience else None,
            )
            present, reason = verdict.accept, verdict.reason
            self.last_refusal = reason
            if verdict.pending:
                shown = cand
            self._look_side = side / 2.0 if shown is not None else 0.0
            if not present:
                log.debug("%s: frame %d candidate at %s (objectness %.3f) not re-locked: %s",
                          self.name, self._frame, tuple(round(v) for v in cand), obj, reason)
        elif relocking:
            self.gate.miss()
            self._look_side = 0.0
        if present:
            if relocking and self._lost > p.redetect_patience:
                self.buffer.restart_cadence()  # a re-found target earns its way into the buffer again
            self._accept(prop, center, scale, X, W, H, relocking, widened)
            present = not self._drifted(frame, W, H, relocking)
        if not present:
            if self._lost == 0:
                self.gate.lose(self._last_tracked_center, self._size)
                log.debug("%s: target lost at frame %d (objectness %.3f)", self.name, self._frame, obj)
            self._lost += 1
            self._velocity = (0.0, 0.0)
        self._score, self._present = obj, present
        t4 = self._timer()

        self.buffer.tick()
        if (
            present
            and self.buffer.refresh_due()
            and obj >= p.refresh_obj_threshold
            and prop.peak >= p.refresh_peak_threshold
            and self._drift == 0  # never a view of a box the patch model doubts
        ):
            zf = self.exemplar_features(frame, self._box())
            self.buffer.push(zf)
            self.gate.calibrate(cosine(zf, self.buffer.zbuf[0, 0]))
            if self.identity is not None:
                self.identity.observe(zf)
            self._refreshed = True
        if present and self.patches is not None and obj >= p.refresh_obj_threshold and self._drift == 0:
            self.patches.learn(frame, self._reported_box(W, H), p.patch_bar)
            if self.identity is not None and p.id_follow and self._frame % p.id_follow == 0:
                self.identity.remember()
        t5 = self._timer()
        self._last_track_seconds = t5 - t0
        self.last_timings = {
            "crop": t1 - t0,
            "preprocess": t2 - t1,
            "inference": t3 - t2,
            "postprocess": t4 - t3,
            "buffer": t5 - t4,
        }
        box = self._clipped(shown, W, H) if shown is not None else self._reported_box(W, H)
        return TrackResult(box, obj, present)

    def _patch_passes(self, frame: np.ndarray, cand: Box) -> Callable[[], bool] | None:
        """The re-lock gate's patch question for `cand` (None when the patch check is off)."""
        model = self.patches
        if model is None:
            return None
        bar = self.params.patch_bar

        def passes() -> bool:
            sr = model.similarity(frame, cand)
            return sr is None or sr >= bar

        return passes

    def _drifted(self, frame: np.ndarray, W: int, H: int, relocking: bool) -> bool:
        """True when the tracked box has been doubted `patch_drift_frames` frames in a row: by the patch
        model (nearer the surround than the target: the box slid off a target that left the view) or,
        when its patches pass, by the identity check (unlike the operator's view: the box moved onto a
        look-alike). The track ends there (the re-lock gate takes over) and those boxes become patch
        negatives, so the gate refuses them too."""
        model, p = self.patches, self.params
        if model is None:
            return False
        patch = None if relocking else patch_of(frame, self._reported_box(W, H))  # a re-lock passed the gate
        sr = model.relative(patch)
        doubt = sr is not None and sr < p.patch_bar
        if self.identity is not None:
            self.identity.forget()  # only this frame's box may be remembered
        if relocking:
            self._id_doubt = False
        elif not doubt and self.identity is not None:
            if self._frame % p.id_every == 0:  # between runs the last verdict stands
                self._id_doubt = self.identity.doubts(self.exemplar_features(frame, self._reported_box(W, H)))
            doubt = self._id_doubt
        if not doubt:
            self._drift, self._drift_patches = 0, []
            return False
        self._drift += 1
        self._drift_patches.append(patch)
        if self._drift < p.patch_drift_frames:
            return False
        why = "unlike the operator's view" if self._id_doubt else "nearer the surround"
        log.debug("%s: frame %d box %s for %d frames (Sr %s): lost", self.name, self._frame, why, self._drift, sr)
        self.last_refusal = f"patches: box {why} for {self._drift} frames"
        model.add_negatives(self._drift_patches)
        self._drift, self._drift_patches = 0, []
        self._id_doubt = False
        return True

    def _similarity_of(self, frame: np.ndarray, cand: Box, home: HomeLook | None) -> Callable[[], float]:
        """The re-lock gate's appearance question for `cand`: the home look's answer when it judged
        this same candidate (the same outputs, decoder and window), else one exemplar-branch run."""
        if home is not None and home.similarity is not None:
            known = home.similarity
            return lambda: known
        return lambda: self._similarity(self.exemplar_features(frame, cand))

    def _wide_look(
        self, frame: np.ndarray, center: tuple[float, float], side: float, threshold: float, obj: float, prop: Proposal,
        scale: float, X: int,
    ) -> tuple[bool, float, Proposal, float, int, float]:
        """The frame the target seems to vanish: look again, wider (`WideLook`), before calling it gone.
        A detection there counts only if it holds the target's colours (the wider window shows more
        of the scene: without the check the one dev video with absent frames, votlt_yamaha, lost a
        third of its right "gone" verdicts). Returns (detected, obj, prop, scale, crop size, side),
        the normal look's values when the wide one finds nothing."""
        assert self.wide is not None
        w_obj, w_prop, w_scale = self.wide.look(frame, center, side, self._pad, self.buffer, self._size)
        if w_obj < threshold:
            return False, obj, prop, scale, X, side
        Xw = self.wide.spec.search_size
        if self.params.colour_gate and not self.colour.check(frame, self._at_belief_size(center, w_prop.cx, w_prop.cy, Xw, w_scale)[2]).passed:
            log.debug("%s: frame %d wide look found colours of the surround, not the target", self.name, self._frame)
            self.last_refusal = "wide look: colours of the surround, not the target"
            return False, obj, prop, scale, X, side
        return True, w_obj, w_prop, w_scale, Xw, side * self.wide.ratio

    def _at_belief_size(
        self, center: tuple[float, float], px: float, py: float, crop_size: int, scale: float
    ) -> tuple[float, float, Box]:
        """(cx, cy, box): crop pixel (px, py) in frame pixels (a crop of `crop_size` px at `scale`
        around `center`) and the box there at the belief's size, what the colour model and the re-lock
        gate judge (a widened window's box size is coarse)."""
        cx = center[0] + (px - crop_size / 2.0) / scale
        cy = center[1] + (py - crop_size / 2.0) / scale
        w, h = self._size
        return cx, cy, (cx - w / 2.0, cy - h / 2.0, w, h)

    def map_candidates(self, floor: float = 0.3, limit: int = 5) -> list[tuple[Box, float]]:
        """The last tracked frame's score-map candidates as (frame box at the belief's size, raw score),
        best first, the chosen one first: local maxima of the map with a raw score of at least `floor`.
        Empty unless that frame was tracked in the normal window while locked. What tracker/candidates.py
        measures: how often the map holds another candidate, and whether the target was one of them."""
        if self._last_map is None:
            return []
        decoder, center, scale, X = self._last_map
        return [(self._at_belief_size(center, px, py, X, scale)[2], raw) for px, py, raw in decoder.local_maxima(floor, limit)]

    def _similarity(self, zf: np.ndarray) -> float:
        """How much a candidate looks like the target: its best cosine over the buffered exemplars
        (slot 0 and the refreshed views of the confidently tracked target)."""
        if self.params.relock_buffer_views:
            slots = [k for k in range(self.buffer.beta) if self.buffer.zmask[0, k] > 0]
        else:
            slots = [0]
        return max(cosine(zf, self.buffer.zbuf[0, k]) for k in slots)

    def _accept(
        self, prop: Proposal, center: tuple[float, float], scale: float, crop_size: int, W: int, H: int, relocking: bool,
        widened: bool,
    ) -> None:
        """Move the belief to the proposal (size smoothed unless re-locked from a widened window)."""
        bx, by, bw, bh = box_from_crop((prop.cx - prop.w / 2.0, prop.cy - prop.h / 2.0, prop.w, prop.h), center, scale, crop_size)
        cx = min(max(bx + bw / 2.0, 0.0), float(W))
        cy = min(max(by + bh / 2.0, 0.0), float(H))
        lr = prop.lr  # also on re-lock: a look-alike of another size must not resize the belief at once
        w = self._size[0] * (1.0 - lr) + bw * lr
        h = self._size[1] * (1.0 - lr) + bh * lr
        m = self.params.min_size
        self._size = (min(max(w, m), float(W)), min(max(h, m), float(H)))
        if relocking:
            log.debug("%s: re-locked at frame %d after %d lost frames", self.name, self._frame, self._lost)
            self._velocity = (0.0, 0.0)
        else:
            n = max(self._frame - self._last_tracked_frame, 1)
            lx, ly = self._last_tracked_center
            self._velocity = ((cx - lx) / n, (cy - ly) / n)
        self._center = (cx, cy)
        self._last_tracked_center = (cx, cy)
        self._last_tracked_frame = self._frame
        self._lost = 0
        self._scan = 0
