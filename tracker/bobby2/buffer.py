"""BOBBY2's exemplar buffer: β_max feature slots, the first pinned, the rest a real FIFO.

Layout matches the track graph's inputs: `zbuf` float32 [1, β, C, h, w] and `zmask` float32 [1, β]
(1 = slot holds an exemplar). Slot 0 always holds the init exemplar (the only one known to be right);
refreshes go into slot 1 and push older refreshes towards slot β-1, the oldest falling out. Two faults
of the authors' release are avoided on purpose and tested: their "shift" copied one slot into all the
others, and their refresh counter was never reset between sequences (here `reset` clears everything).

Pure numpy; the arrays are allocated once and handed to onnxruntime as they are.
"""

from __future__ import annotations

import numpy as np

from tracker.base import TrackerError


class BufferError(TrackerError):
    """An exemplar feature does not fit the buffer (wrong shape), or the buffer was used before reset."""


class ExemplarBuffer:
    """β slots of exemplar features plus the refresh cadence counter."""

    def __init__(
        self,
        beta: int,
        feature_shape: tuple[int, int, int],
        xi: int = 10,
        active: int | None = None,
        pinned: int = 1,
    ) -> None:
        """`beta` slots as the model expects; only the first `active` (default all) are ever filled;
        the first `pinned` of them hold the init exemplar for good (its weight in a mean fusion)."""
        if beta < 1:
            raise BufferError(f"buffer needs at least one slot, got beta={beta}")
        active = beta if active is None else active
        if not 1 <= active <= beta:
            raise BufferError(f"active slots must be in 1..{beta} (the model's beta), got {active}")
        if len(feature_shape) != 3 or min(feature_shape) < 1:
            raise BufferError(f"feature_shape must be (C, h, w) with positive sizes, got {feature_shape!r}")
        if xi < 0:
            raise BufferError(f"refresh interval xi must be >= 0, got {xi}")
        if not 1 <= pinned <= active:
            raise BufferError(f"pinned slots must be in 1..{active} (the active slots), got {pinned}")
        self.beta = beta
        self.active = active
        self.feature_shape = tuple(feature_shape)
        self.xi = xi
        self.pinned = pinned
        self.zbuf = np.zeros((1, beta, *feature_shape), np.float32)
        self.zmask = np.zeros((1, beta), np.float32)
        self._since_refresh = 0
        self.refresh_count = 0

    # ------------------------------------------------------------------ state
    @property
    def filled(self) -> int:
        """Number of slots holding an exemplar."""
        return int(self.zmask.sum())

    @property
    def frames_since_refresh(self) -> int:
        return self._since_refresh

    def _check(self, feature: np.ndarray) -> np.ndarray:
        f = np.asarray(feature, dtype=np.float32)
        if f.shape == (1, *self.feature_shape):
            f = f[0]
        if f.shape != self.feature_shape:
            raise BufferError(f"exemplar feature shape {f.shape} does not match the buffer's {self.feature_shape}")
        return f

    # --------------------------------------------------------------- updates
    def reset(self, first: np.ndarray) -> None:
        """Start a sequence: the pinned slots = the init exemplar, every other slot empty, counters zero."""
        f = self._check(first)
        self.zbuf.fill(0.0)
        self.zmask.fill(0.0)
        self.zbuf[0, : self.pinned] = f
        self.zmask[0, : self.pinned] = 1.0
        self._since_refresh = 0
        self.refresh_count = 0

    def push(self, feature: np.ndarray) -> None:
        """FIFO insert into the slots after the pinned ones (newest first); the pinned slots stay.

        With no unpinned active slot there is nothing to refresh and the call only restarts the cadence counter.
        """
        f = self._check(feature)
        if self.zmask[0, 0] == 0.0:
            raise BufferError("push() before reset(): the buffer has no init exemplar")
        n, p = self.active, self.pinned
        if n > p:
            # A real shift, oldest last: numpy copies overlapping slices through a temporary.
            self.zbuf[0, p + 1 : n] = self.zbuf[0, p : n - 1]
            self.zmask[0, p + 1 : n] = self.zmask[0, p : n - 1]
            self.zbuf[0, p] = f
            self.zmask[0, p] = 1.0
        self._since_refresh = 0
        self.refresh_count += 1

    def set_slot(self, index: int, feature: np.ndarray) -> None:
        """Overwrite one slot (experiments: distractor exemplars). Slot 0 may be set too."""
        if not 0 <= index < self.beta:
            raise BufferError(f"slot {index} outside 0..{self.beta - 1}")
        self.zbuf[0, index] = self._check(feature)
        self.zmask[0, index] = 1.0

    # --------------------------------------------------------------- cadence
    def tick(self) -> None:
        """Count one tracked (not dropped) frame towards the next refresh."""
        self._since_refresh += 1

    def restart_cadence(self) -> None:
        """Start counting towards the next refresh from zero without refreshing (after a re-lock: the
        re-found target must be tracked ξ frames before one of its frames may enter the buffer)."""
        self._since_refresh = 0

    def refresh_due(self) -> bool:
        """True once ξ tracked frames have passed since init or the last refresh.

        It stays True until a confident frame actually refreshes the buffer, so an unconfident
        ξ-th frame postpones the refresh instead of skipping a whole interval.
        """
        return self.xi > 0 and self.active > self.pinned and self._since_refresh >= self.xi
