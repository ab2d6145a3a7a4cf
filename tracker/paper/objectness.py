"""bobby2-paper's objectness verdict: features of the SiamFC responses, and the small head that reads them.

Why features of the response and not a learned head on the raw features: the paper's objectness is
a classifier trained jointly with the box branch on 1.3 M ImageNet-VID samples; this project has
about 5,000 non-test frames, and a head that saw raw features memorised its clips (FACTS.md). What
generalises across videos are scale-free facts about the correlation itself: how strong the peak is
against the one seen on the init frame, how clean it is (peak-to-sidelobe), how well the patch under
the peak matches each buffered exemplar as a cosine (a look-alike matches the newest views, rarely
the operator's own), and how far the peak jumped. `FEATURES` names them; `ObjectnessHead` is a
two-layer MLP over them (tracker/training/paper_objectness.py trains it), run here in numpy.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracker.base import TrackerUnavailable

#: SiamFC's xcorr scale inside the graphs (tracker/training/siamfc_net.py OUT_SCALE)
OUT_SCALE = 0.001
EPS = 1e-9

FEATURES: tuple[str, ...] = (
    "rel_peak",  # fused peak / fused peak on the init frame
    "rel_peak0",  # init exemplar's response at the peak / its peak on the init frame
    "cos0",  # cosine of the patch under the peak with the init exemplar
    "cos_best",  # best cosine over the buffered exemplars
    "rel_cos0",  # cos0 / cos0 on the init frame
    "psr",  # peak-to-sidelobe ratio of the fused map: (peak - mean) / std
    "sidelobe",  # second peak (outside 2 cells) against the peak, both above the mean
    "offset",  # peak distance from the window centre, in half-maps (8 cells)
)


@dataclass(frozen=True)
class Reference:
    """What the init frame looked like to the tracker: the yardstick for the relative features."""

    peak: float
    peak0: float
    cos0: float


@dataclass(frozen=True)
class Look:
    """One frame's correlation at the scale whose raw peak is highest: what the features are computed from."""

    responses: np.ndarray  # [K, 17, 17] raw per-exemplar responses (K = filled slots)
    energy: np.ndarray  # [17, 17] squared norm of the search patch under each window
    fused: np.ndarray  # [17, 17]


def pick_scale(responses: np.ndarray, energy: np.ndarray, fused: np.ndarray, penalty: float) -> Look:
    """The Look at the scale SiamFC would most likely pick (raw maps, off-centre scales penalised)."""
    peaks = fused.reshape(fused.shape[0], -1).max(axis=1).astype(np.float64)
    half = fused.shape[0] // 2
    peaks[:half] *= penalty
    peaks[half + 1 :] *= penalty
    s = int(np.argmax(peaks))
    return Look(responses[s], energy[s, 0], fused[s])


def peak_cosines(look: Look, kernel_norms: np.ndarray) -> tuple[int, int, np.ndarray]:
    """(row, col) of the fused peak and the cosine of the patch there with each exemplar."""
    r, c = np.unravel_index(int(np.argmax(look.fused)), look.fused.shape)
    patch = float(np.sqrt(max(float(look.energy[r, c]), 0.0)))
    cos = look.responses[:, r, c] / (OUT_SCALE * kernel_norms[: look.responses.shape[0]] * patch + EPS)
    return int(r), int(c), cos.astype(np.float64)


def reference(look: Look, kernel_norms: np.ndarray) -> Reference:
    r, c, cos = peak_cosines(look, kernel_norms)
    return Reference(
        peak=max(float(look.fused[r, c]), EPS), peak0=max(float(look.responses[0].max()), EPS), cos0=max(float(cos[0]), EPS)
    )


def features(look: Look, kernel_norms: np.ndarray, ref: Reference) -> np.ndarray:
    """The `FEATURES` vector (float64) of one frame."""
    fused = look.fused.astype(np.float64)
    r, c, cos = peak_cosines(look, kernel_norms)
    peak = float(fused[r, c])
    mean, std = float(fused.mean()), float(fused.std())
    masked = fused.copy()
    masked[max(r - 2, 0) : r + 3, max(c - 2, 0) : c + 3] = -np.inf
    second = float(masked.max())
    mid = (fused.shape[0] - 1) / 2.0
    return np.array(
        [
            peak / ref.peak,
            float(look.responses[0, r, c]) / ref.peak0,
            float(cos[0]),
            float(cos.max()),
            float(cos[0]) / ref.cos0,
            (peak - mean) / (std + EPS),
            (second - mean) / (peak - mean + EPS),
            float(np.hypot(r - mid, c - mid)) / mid,
        ]
    )


class ObjectnessHead:
    """p(target present and under the box) from the `FEATURES` vector: standardise, ReLU MLP, logistic."""

    def __init__(self, path: Path) -> None:
        if not path.is_file():
            raise TrackerUnavailable(
                f"bobby2-paper: objectness head {path} is missing; produce it with "
                "`python -m tracker.training.paper_objectness train` (tracker/training/paper_objectness.py)"
            )
        try:
            with np.load(path, allow_pickle=False) as data:
                self.meta: dict[str, Any] = json.loads(str(data["meta"]))
                self._mu, self._sigma = data["mu"].astype(np.float64), data["sigma"].astype(np.float64)
                self._w1, self._b1 = data["w1"].astype(np.float64), data["b1"].astype(np.float64)
                self._w2, self._b2 = data["w2"].astype(np.float64), data["b2"].astype(np.float64)
        except (OSError, KeyError, ValueError) as exc:
            raise TrackerUnavailable(f"bobby2-paper: objectness head {path} is unreadable: {exc}") from exc
        names = tuple(self.meta.get("features", ()))
        if names != FEATURES:
            raise TrackerUnavailable(
                f"bobby2-paper: objectness head {path} was trained on features {names}, the runtime computes {FEATURES}; retrain it"
            )
        self.path = path

    def __call__(self, feats: np.ndarray) -> float:
        x = (np.asarray(feats, np.float64) - self._mu) / self._sigma
        h = np.maximum(x @ self._w1 + self._b1, 0.0)
        logit = float((h @ self._w2 + self._b2).reshape(-1)[0])
        return 1.0 / (1.0 + np.exp(-np.clip(logit, -40.0, 40.0)))
