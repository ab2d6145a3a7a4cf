"""Synthetic training sequences with exact ground truth.

Real object crops (cut from training clips' boxes) are pasted onto other training frames' backgrounds
and moved: smooth motion, scale and aspect change, motion blur, illumination change, an occluder that
crosses the target, and look-alike distractors (a recoloured copy of the target and other objects).
Frames are rendered on demand from a per-sequence plan, so a sequence costs almost no memory and
`read_frame(i)` always returns the same pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SynthConfig:
    length: int = 60
    width: int = 480
    height: int = 270
    min_size: float = 16.0  # target's longer side at start, frame pixels
    max_size: float = 110.0
    max_speed: float = 6.0  # px per frame
    occlusion_prob: float = 0.4
    lookalike_prob: float = 0.5
    max_other_distractors: int = 2
    blur_prob: float = 0.5
    absent_occlusion: float = 0.8  # fraction of the target hidden from which a frame counts as absent


@dataclass(frozen=True)
class _Track:
    """Per-frame boxes (x, y, w, h) of one pasted object."""

    boxes: np.ndarray  # (N, 4)


def _random_track(rng: np.random.Generator, cfg: SynthConfig, patch_shape: tuple[int, ...], size: float) -> _Track:
    ph, pw = patch_shape[:2]
    aspect0 = pw / max(ph, 1)
    n = cfg.length
    log_scale = np.cumsum(rng.normal(0.0, 0.02, n))
    log_scale = np.clip(log_scale - log_scale[0], math.log(0.6), math.log(1.7))
    log_aspect = np.clip(np.cumsum(rng.normal(0.0, 0.01, n)), -0.2, 0.2)
    longer = size * np.exp(log_scale)
    aspect = aspect0 * np.exp(log_aspect)
    w = np.where(aspect >= 1, longer, longer * aspect)
    h = np.where(aspect >= 1, longer / aspect, longer)
    boxes = np.zeros((n, 4), np.float64)
    x = rng.uniform(0, max(cfg.width - w[0], 1.0))
    y = rng.uniform(0, max(cfg.height - h[0], 1.0))
    v = rng.uniform(-cfg.max_speed, cfg.max_speed, 2) * rng.uniform(0.2, 1.0)
    for i in range(n):
        v = np.clip(v + rng.normal(0.0, 0.6, 2), -cfg.max_speed, cfg.max_speed)
        x, y = x + v[0], y + v[1]
        if x < 0 or x + w[i] > cfg.width:
            v[0] = -v[0]
            x = float(np.clip(x, 0, max(cfg.width - w[i], 0)))
        if y < 0 or y + h[i] > cfg.height:
            v[1] = -v[1]
            y = float(np.clip(y, 0, max(cfg.height - h[i], 0)))
        boxes[i] = (x, y, w[i], h[i])
    return _Track(boxes)


def _feather_alpha(h: int, w: int) -> np.ndarray:
    """A rectangle alpha with a 2-pixel soft edge, so pasted crops do not show hard seams."""
    a = np.ones((h, w), np.float32)
    e = min(2, h // 4, w // 4)
    for k in range(e):
        v = (k + 1) / (e + 1)
        a[k, :] = np.minimum(a[k, :], v)
        a[h - 1 - k, :] = np.minimum(a[h - 1 - k, :], v)
        a[:, k] = np.minimum(a[:, k], v)
        a[:, w - 1 - k] = np.minimum(a[:, w - 1 - k], v)
    return a


def _paste(frame: np.ndarray, patch: np.ndarray, box: np.ndarray) -> None:
    x, y, w, h = box
    x0, y0 = int(round(x)), int(round(y))
    wi, hi = max(int(round(w)), 2), max(int(round(h)), 2)
    x1, y1 = min(x0 + wi, frame.shape[1]), min(y0 + hi, frame.shape[0])
    xs, ys = max(x0, 0), max(y0, 0)
    if x1 <= xs or y1 <= ys:
        return
    scaled = cv2.resize(patch, (wi, hi), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    alpha = _feather_alpha(hi, wi)[ys - y0 : y1 - y0, xs - x0 : x1 - x0, None]
    region = frame[ys:y1, xs:x1].astype(np.float32)
    src = scaled[ys - y0 : y1 - y0, xs - x0 : x1 - x0]
    frame[ys:y1, xs:x1] = (alpha * src + (1.0 - alpha) * region).astype(frame.dtype)


def _motion_blur(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    length = int(min(math.hypot(dx, dy), 9))
    if length < 3:
        return img
    k = np.zeros((length, length), np.float32)
    c = (length - 1) / 2.0
    ang = math.atan2(dy, dx)
    for t in np.linspace(-c, c, 2 * length):
        k[int(round(c + t * math.sin(ang))), int(round(c + t * math.cos(ang)))] = 1.0
    return cv2.filter2D(img, -1, k / k.sum())


def _box_overlap_fraction(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of box a covered by box b."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return float(ix * iy / max(a[2] * a[3], 1e-6))


class SyntheticSequence:
    """One rendered-on-demand sequence; same attributes as a dataset sequence (name, boxes, absent)."""

    def __init__(
        self,
        name: str,
        background: np.ndarray,
        target: np.ndarray,
        others: list[np.ndarray],
        seed: int,
        config: SynthConfig | None = None,
    ) -> None:
        cfg = config or SynthConfig()
        if target.ndim != 3 or min(target.shape[:2]) < 4:
            raise ValueError(f"{name}: target patch too small or not BGR: {target.shape}")
        self.name = name
        self.config = cfg
        rng = np.random.default_rng(seed)
        self._background = cv2.resize(background, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA)
        self._target = target
        size = float(rng.uniform(cfg.min_size, cfg.max_size))
        self._target_track = _random_track(rng, cfg, target.shape, size)
        self._distractors: list[tuple[np.ndarray, _Track]] = []
        if rng.random() < cfg.lookalike_prob:
            look = target.astype(np.float32) * rng.uniform(0.8, 1.2, 3) + rng.uniform(-20, 20, 3)
            look_patch = np.clip(look, 0, 255).astype(np.uint8)
            dsize = size * float(rng.uniform(0.7, 1.3))
            self._distractors.append((look_patch, _random_track(rng, cfg, target.shape, dsize)))
        n_other = int(rng.integers(0, cfg.max_other_distractors + 1)) if others else 0
        for k in range(n_other):
            patch = others[k % len(others)]
            dsize = float(rng.uniform(cfg.min_size, cfg.max_size))
            self._distractors.append((patch, _random_track(rng, cfg, patch.shape, dsize)))
        # Illumination: slow gain/bias drift; blur: along the target's motion.
        t = np.arange(cfg.length)
        amp, omega, phase = rng.uniform(0.0, 0.35), rng.uniform(0.03, 0.15), rng.uniform(0, 2 * math.pi)
        self._gain = 1.0 + amp * np.sin(omega * t + phase)
        self._bias = rng.uniform(-15, 15) * np.cos(omega * t)
        self._blur = bool(rng.random() < cfg.blur_prob)
        # Occluder: a background patch sliding across the target for part of the sequence.
        self._occluder: tuple[np.ndarray, np.ndarray] | None = None
        boxes = self._target_track.boxes.copy()
        absent = np.zeros(cfg.length, bool)
        if rng.random() < cfg.occlusion_prob:
            start = int(rng.integers(cfg.length // 4, max(cfg.length // 4 + 1, cfg.length - 10)))
            dur = int(rng.integers(4, 16))
            occ_boxes = np.full((cfg.length, 4), np.nan)
            for i in range(start, min(start + dur, cfg.length)):
                tb = boxes[i]
                frac = (i - start + 0.5) / dur
                ow, oh = tb[2] * rng.uniform(0.8, 1.6), tb[3] * rng.uniform(0.8, 1.6)
                ox = tb[0] + tb[2] / 2 - ow / 2 + (frac - 0.5) * 2.5 * tb[2]
                occ_boxes[i] = (ox, tb[1] + tb[3] / 2 - oh / 2, ow, oh)
            bx = int(rng.integers(0, max(cfg.width - 40, 1)))
            by = int(rng.integers(0, max(cfg.height - 40, 1)))
            occ_patch = self._background[by : by + 40, bx : bx + 40].copy()
            self._occluder = (occ_patch, occ_boxes)
            for i in range(cfg.length):
                if np.isfinite(occ_boxes[i, 0]) and _box_overlap_fraction(boxes[i], occ_boxes[i]) >= cfg.absent_occlusion:
                    absent[i] = True
        boxes[absent] = np.nan
        self.boxes = boxes
        self.absent = absent

    def __len__(self) -> int:
        return self.config.length

    def read_frame(self, i: int) -> np.ndarray:
        if not 0 <= i < self.config.length:
            raise IndexError(f"{self.name}: frame {i} outside 0..{self.config.length - 1}")
        frame = self._background.copy()
        for patch, track in self._distractors:
            _paste(frame, patch, track.boxes[i])
        target = self._target_track.boxes[i]
        if self._blur and i > 0:
            d = target[:2] - self._target_track.boxes[i - 1][:2]
            patch = _motion_blur(self._target, float(d[0]), float(d[1]))
        else:
            patch = self._target
        _paste(frame, patch, target)
        if self._occluder is not None and np.isfinite(self._occluder[1][i, 0]):
            _paste(frame, self._occluder[0], self._occluder[1][i])
        return cv2.convertScaleAbs(frame, alpha=float(self._gain[i]), beta=float(self._bias[i]))
