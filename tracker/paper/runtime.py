"""bobby2-paper: SiamFC with the paper's exemplar buffer, objectness verdict and frame dropping.

Why built on `tracker.siamfc.SiamFCTracker` rather than beside it: the question the paper raises is
whether its parts make a Siamese AlexNet tracker better than SiamFC, so SiamFC's localisation
(scales, cosine window, scale penalty, size learning rate, crops) must be the very same code, and
only the parts are added. This class overrides one step, `response_maps`: it correlates the search
features with every buffered exemplar in one graph run (tracker/training/siamfc_net.py ``--paper``)
and hands SiamFC the (anchor-weighted) mean of the β maps. Everything SiamFC does with a map is inherited unchanged.
With β = 1, ξ = 0, the verdict off and no dropping it *is* SiamFC (tests/test_bobby2_paper.py).

Added on top, each switchable (tracker/paper/params.py):
- buffer (β, ξ): slot 0 keeps the init exemplar; every ξ tracked frames the view at the current box
  is taken into the next of slots 1..β-1 (FIFO), gated by objectness when the verdict is on;
- verdict: a small trained head (tracker/paper/objectness.py) on scale-free response features says
  present/absent; absent frames do not move the belief (`hold_when_absent`) and never refresh;
- dropping (η): every η-th frame runs no network; the box moves on at the last measured velocity.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tracker.base import Box, TrackerError, TrackResult, check_box, check_frame
from tracker.crop import context_side, crop_square
from tracker.paper.objectness import Look, ObjectnessHead, Reference, features, pick_scale, reference
from tracker.paper.params import PaperParams
from tracker.siamfc import SiamFCTracker, _nchw


class PaperTracker(SiamFCTracker):
    """`init(frame, box)` then `update(frame)`; see the module docstring for what differs from SiamFC."""

    def __init__(
        self,
        name: str,
        exemplar: Path,
        paper_search: Path,
        params: PaperParams,
        head: ObjectnessHead | None,
        *,
        record: bool = False,
    ) -> None:
        """`record`: compute the objectness features every frame even with the verdict off (the
        training-data collector, tracker/training/paper_objectness.py, reads `last_features`)."""
        super().__init__(name, exemplar, paper_search, threads=params.threads, params=params.siamfc)
        if params.verdict_on and head is None:
            raise TrackerError(f"{name}: the objectness verdict is on but no head was given")
        self.paper = params
        self.head = head
        self._observe = params.verdict_on or record
        self._kernels: np.ndarray | None = None  # [beta, C, 6, 6]
        self._norms = np.zeros(params.beta, np.float64)
        self._filled = 0
        self._next_slot = 1
        self._held: set[int] = set()  # slots refreshes skip (set_slot(..., hold=True)); empty in normal use
        self._since_refresh = 0
        self._frame = 0
        self._since_look = 0
        self._velocity = (0.0, 0.0)
        self._ref: Reference | None = None
        self._last_raw: tuple[np.ndarray, np.ndarray] | None = None
        self._last_result: TrackResult | None = None
        self.last_features: np.ndarray | None = None
        self.last_objectness: float | None = None
        self.refreshes = 0

    # --- SiamFC's one overridden step -------------------------------------------------------------
    def response_maps(self, frame: np.ndarray) -> np.ndarray:
        """The β exemplars' responses fused by their mean, [scales, 17, 17] (with β = 1: SiamFC's map)."""
        if self._kernels is None:
            raise TrackerError(f"{self.name}: update() before init()")
        p = self.params
        for i, f in enumerate(p.scale_factors):
            crop_square(frame, self._center, self._x_side * float(f), p.search_size, self._pad, out=self._x[i])
        response, energy = self._search.run(None, {"x": _nchw(self._x), "kernels": self._kernels[: self._filled]})
        response = np.asarray(response)
        self._last_raw = (response, np.asarray(energy))
        return self._fuse(response)

    def _fuse(self, response: np.ndarray) -> np.ndarray:
        """[S, K, 17, 17] -> [S, 17, 17]: slot 0 weighted `anchor_slots`, each refreshed view 1."""
        n = self._filled
        if n == 1:
            fused: np.ndarray = response[:, 0]
            return fused
        a = float(min(self.paper.anchor_slots, self.paper.beta))
        weights = np.full(n, 1.0 / (a + n - 1), np.float32)
        weights[0] = a / (a + n - 1)
        return np.tensordot(response, weights, axes=([1], [0])).astype(np.float32)

    # --- tracker interface --------------------------------------------------------------------------
    def init(self, frame: np.ndarray, box: Box) -> None:
        super().init(frame, box)  # SiamFC's exemplar, crop geometry and padding colour
        assert self._kernel is not None
        k = np.asarray(self._kernel, np.float32)
        self._kernels = np.zeros((self.paper.beta, *k.shape[1:]), np.float32)
        self._kernels[0] = k[0]
        self._norms[:] = 0.0
        self._norms[0] = float(np.linalg.norm(k[0]))
        self._filled, self._next_slot, self._since_refresh = 1, 1, 0
        self._held.clear()
        self._frame, self._since_look, self._velocity = 0, 0, (0.0, 0.0)
        self._last_result = TrackResult(box, 1.0, True)
        self.refreshes = 0
        self._ref = None
        if self._observe:
            # the yardstick: how the target looks to this exemplar on its own frame
            fused = self.response_maps(frame)
            self._ref = reference(self._look(fused), self._norms)

    def update(self, frame: np.ndarray) -> TrackResult:
        check_frame(frame)
        if self._kernels is None or self._last_result is None:
            raise TrackerError(f"{self.name}: update() before init()")
        self._frame += 1
        self._since_look += 1
        eta = self.paper.drop_interval
        if eta and self._frame % eta == 0:
            return self._drop(frame)
        t0 = time.perf_counter()
        before = (self._center, self._size, self._z_side, self._x_side)
        result = super().update(frame)  # SiamFC's localisation on the fused map
        present, score = True, result.score
        if self._observe:
            assert self._ref is not None
            self.last_features = features(self._look(self._fused_from_last()), self._norms, self._ref)
        if self.paper.verdict_on:
            assert self.last_features is not None and self.head is not None
            score = self.head(self.last_features)
            self.last_objectness = score
            present = score >= self.paper.presence_threshold
        gap = self._since_look
        self._since_look = 0
        if not present and self.paper.hold_when_absent:
            self._center, self._size, self._z_side, self._x_side = before
            self._velocity = (0.0, 0.0)
        else:
            self._velocity = ((self._center[0] - before[0][0]) / gap, (self._center[1] - before[0][1]) / gap)
        self._since_refresh += 1
        if present and self._refresh_due(score):
            self._refresh(frame)
        w, h = self._size
        box = (self._center[0] - w / 2.0, self._center[1] - h / 2.0, w, h)
        self._last_result = TrackResult(box, min(max(float(score), 0.0), 1.0), present)
        self.last_timings["total"] = time.perf_counter() - t0
        return self._last_result

    # --- the buffer from outside (tracker/experiments.py's distractor slots) -------------------------
    @property
    def active_slots(self) -> int:
        """Exemplar slots the buffer has (β); slot 0 is the init exemplar, refreshes rotate through the rest."""
        return self.paper.beta

    @property
    def filled_slots(self) -> int:
        """Slots holding an exemplar (1 after init; grows with refreshes or `set_slot`); the fused map is their mean."""
        return self._filled

    def exemplar_kernel(self, frame: np.ndarray, box: Box) -> np.ndarray:
        """The exemplar kernel [C, 6, 6] of `box` in `frame`, cropped as `init` crops the target's
        (SiamFC's context, the init frame's padding colour once initialised)."""
        check_frame(frame)
        x, y, w, h = check_box(box, frame)
        p = self.params
        if self._kernels is None:
            mean = frame.reshape(-1, 3).mean(axis=0)
            pad = (float(mean[0]), float(mean[1]), float(mean[2]))
        else:
            pad = self._pad
        z, _ = crop_square(frame, (x + w / 2.0, y + h / 2.0), context_side(w, h, p.context), p.exemplar_size, pad)
        kernel: np.ndarray = np.asarray(self._exemplar.run(None, {"z": _nchw(z[None])})[0], np.float32)[0]
        return kernel

    def slot_kernel(self, index: int) -> np.ndarray:
        """A copy of the kernel in slot `index` (zeros for a slot not filled yet)."""
        kernels = self._require_kernels()
        self._check_slot(index)
        return kernels[index].copy()

    def set_slot(self, index: int, kernel: np.ndarray, *, hold: bool = False) -> None:
        """Put `kernel` into slot `index` (after `init`; slots fill without gaps, so `index` <= `filled_slots`).

        `hold`: refreshes skip this slot from now on (until the next `init`), so the views they take
        keep rotating through the other slots instead of landing in, and being lost to, a held one;
        with every slot after 0 held nothing refreshes. Tracking itself is unchanged by this method
        except through what the slot now holds.
        """
        kernels = self._require_kernels()
        self._check_slot(index)
        if index > self._filled:
            raise TrackerError(f"{self.name}: slot {index} would leave a gap (slots 0..{self._filled - 1} are filled)")
        k = np.asarray(kernel, np.float32)
        if k.shape == (1, *kernels.shape[1:]):
            k = k[0]
        if k.shape != kernels.shape[1:]:
            raise TrackerError(f"{self.name}: kernel shape {k.shape} does not fit the buffer's {kernels.shape[1:]}")
        kernels[index] = k
        self._norms[index] = float(np.linalg.norm(k))
        self._filled = max(self._filled, index + 1)
        if hold and index > 0:
            self._held.add(index)
            if self._next_slot in self._held:
                self._next_slot = self._following(self._next_slot)

    def _require_kernels(self) -> np.ndarray:
        if self._kernels is None:
            raise TrackerError(f"{self.name}: the buffer is empty before init()")
        return self._kernels

    def _check_slot(self, index: int) -> None:
        if not 0 <= index < self.paper.beta:
            raise TrackerError(f"{self.name}: slot {index} outside 0..{self.paper.beta - 1}")

    def _following(self, slot: int) -> int:
        """The rotating slot after `slot` (1..β-1, held ones skipped); `slot` itself when no other is free."""
        beta = self.paper.beta
        nxt = slot
        for _ in range(beta - 1):
            nxt = nxt + 1 if nxt + 1 < beta else 1
            if nxt not in self._held:
                return nxt
        return slot

    # --- the paper's parts --------------------------------------------------------------------------
    def _refresh_due(self, score: float) -> bool:
        p = self.paper
        if p.beta < 2 or p.xi == 0 or self._since_refresh < p.xi:
            return False
        if len(self._held) >= p.beta - 1:
            return False  # every rotating slot is held (experiments): nowhere to put a view
        return not (p.verdict_on and score < p.refresh_threshold)

    def _refresh(self, frame: np.ndarray) -> None:
        """Take the view at the current belief into the next rotating slot (slot 0 is never replaced)."""
        assert self._kernels is not None
        z, _ = crop_square(frame, self._center, self._z_side, self.params.exemplar_size, self._pad)
        k = np.asarray(self._exemplar.run(None, {"z": _nchw(z[None])})[0], np.float32)[0]
        slot = self._next_slot
        self._kernels[slot] = k
        self._norms[slot] = float(np.linalg.norm(k))
        self._filled = max(self._filled, slot + 1)
        self._next_slot = self._following(slot)
        self._since_refresh = 0
        self.refreshes += 1

    def _drop(self, frame: np.ndarray) -> TrackResult:
        """A dropped frame: no network; the belief moves on at the last velocity (clamped to the frame)."""
        assert self._last_result is not None
        H, W = frame.shape[:2]
        cx = min(max(self._center[0] + self._velocity[0], 0.0), float(W))
        cy = min(max(self._center[1] + self._velocity[1], 0.0), float(H))
        self._center = (cx, cy)
        w, h = self._size
        self.last_timings = {"dropped": 1.0}
        self._last_result = TrackResult((cx - w / 2.0, cy - h / 2.0, w, h), self._last_result.score, self._last_result.present)
        return self._last_result

    def _fused_from_last(self) -> np.ndarray:
        assert self._last_raw is not None
        return self._fuse(self._last_raw[0])

    def _look(self, fused: np.ndarray) -> Look:
        assert self._last_raw is not None
        response, energy = self._last_raw
        return pick_scale(response[:, : self._filled], energy, fused, self.params.scale_penalty)
