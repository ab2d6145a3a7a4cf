"""Is the tracked box still the operator's target, or a look-alike it moved onto? (the identity check)

The exemplar buffer's features, as the re-lock gate compares them (best of the buffer, whole 8x8 map),
barely tell the target from a look-alike the box moved onto: on the shipped runtime's present-called
dev frames the AUC of on-target over wrong boxes is 0.484. Two things hide it: the map's outer ring is
context (the scene around the box, the same for both), and refreshed views let the look-alike into the
buffer. The same network's features of the box's *central half*, pooled to one vector and compared with
the operator's own view only, separate them at AUC 0.678 (EXPERIMENTS "Re-locks that refuse the
target"). This module keeps that reference and its bar; the tracker runs the exemplar graph on the
reported box and asks `doubts`.

The bar follows the target's own history, not a constant: cosines of this kind crowd near 1 and their
spread differs by target. Calibrated at init on the jittered views of the operator's box, then on every
buffer refresh (a confident view) and every few confidently tracked boxes, a box is below the bar
under `ratio` x the history's 10 % quantile. Below it, a box is doubted only if it is also unlike the
last box remembered (a few frames before): wakeboard7's rider, growing from 9 to 15 px wide in 8
frames, drifts from the operator's view but stays like itself (Bobby2Params.id_recent).
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: Cosines kept for the bar: a refresh every 10th and a remembered box every 5th confident frame
#: (the defaults) fill it in about 210 frames, 7 s at 30 fps.
HISTORY = 64
#: The history's quantile the bar is a fraction of (the target's own low tail, not its typical view).
QUANTILE = 0.1


def pooled_core(features: np.ndarray) -> np.ndarray:
    """The central half of a [1, C, h, w] (or [C, h, w]) feature map, averaged to one C-vector."""
    g = np.asarray(features, dtype=np.float32)
    g = g.reshape(g.shape[-3], g.shape[-2], g.shape[-1])
    h, w = g.shape[1:]
    return g[:, h // 4 : h - h // 4, w // 4 : w - w // 4].mean(axis=(1, 2))


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """Cosine similarity of two vectors (0 when either is all zeros)."""
    fa, fb = np.ravel(a).astype(np.float64), np.ravel(b).astype(np.float64)
    na, nb = float(np.linalg.norm(fa)), float(np.linalg.norm(fb))
    if na == 0.0 or nb == 0.0:
        return 0.0
    return float(fa @ fb / (na * nb))


class IdentityCheck:
    """The operator's view of the target and the bar a tracked box must reach.

    `ratio`: a box is below the bar under ratio x the 10 % quantile of the history's cosines with the
    operator's view. The history holds the jittered init views, every confident refresh view and,
    with `remember`, the tracked boxes the tracker chose to learn from, so the bar follows a target
    that grows or turns. `recent` (0 = off): a box below the bar is doubted only if its cosine with
    the last remembered box is below `recent` too: a look-alike is unlike the target of a few frames
    ago, a target whose look drifts from the operator's view is not.
    """

    def __init__(self, ratio: float, recent: float = 0.0) -> None:
        self.ratio, self.recent = ratio, recent
        self._operator: np.ndarray | None = None
        self._recent: np.ndarray | None = None  # the last remembered box's core
        self._history: deque[float] = deque(maxlen=HISTORY)
        self.last: float | None = None  # the last box's cosine (`doubts`), for `remember`
        self._last_core: np.ndarray | None = None

    def reset(self, operator_view: np.ndarray, jittered_views: list[np.ndarray]) -> None:
        """Start from the operator's box: its features and its jittered neighbours' (the first bar)."""
        self._operator = pooled_core(operator_view)
        self._recent = self._operator
        self._history.clear()
        self._history.extend(self.similarity(v) for v in jittered_views)
        self.forget()

    def similarity(self, features: np.ndarray) -> float:
        """Cosine of features [1, C, h, w] (pooled core) with the operator's view."""
        return self._to_operator(pooled_core(features))

    def _to_operator(self, core: np.ndarray) -> float:
        if self._operator is None:
            raise RuntimeError("IdentityCheck used before reset")
        return cosine(core, self._operator)

    def forget(self) -> None:
        """A new frame: no box judged on it yet, so nothing for `remember` to take."""
        self.last, self._last_core = None, None

    def bar(self) -> float:
        """The cosine a box must reach (0 while there is no history)."""
        if not self._history:
            return 0.0
        return self.ratio * float(np.quantile(np.asarray(self._history), QUANTILE))

    def observe(self, view: np.ndarray) -> None:
        """A confident view [1, C, h, w] (a buffer refresh): its cosine joins the history."""
        self._history.append(self.similarity(view))

    def remember(self) -> None:
        """The last box judged (`doubts`) was confidently tracked: its cosine joins the history and it
        becomes the `recent` reference."""
        if self.last is not None:
            self._history.append(self.last)
            self._recent = self._last_core
            self.forget()

    def doubts(self, features: np.ndarray) -> bool:
        """True when the box's features [1, C, h, w] fall below the bar (and, with `recent`, are unlike
        the last remembered box too)."""
        core = pooled_core(features)
        self.last, self._last_core = self._to_operator(core), core
        if self.last >= self.bar():
            return False
        return self.recent <= 0 or self._recent is None or cosine(core, self._recent) < self.recent
