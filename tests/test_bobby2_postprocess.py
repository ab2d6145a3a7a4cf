"""BOBBY2 post-processing: the fast MapDecoder against the plain maths it replaces.

`reference_decode` below is the straightforward formulation (the decoder as first written, one numpy
expression per step, new arrays everywhere). The tuned `MapDecoder.decode` must give the very same
floats, bit for bit, for the normal decoder and the re-detection one (window_influence 0): on random
maps, on made-up maps that look like a real response, on degenerate ones (ties, NaN, inf, tiny and
huge boxes), and on the maps the shipped BOBBY2 model produces on a real clip.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
from conftest import shared_path

from tracker.base import TrackerError, TrackerUnavailable
from tracker.bobby2 import build_bobby2
from tracker.bobby2.postprocess import MapDecoder, Proposal, decode_box
from tracker.datasets import load_got10k_sequence

# (score_size, stride, offset): the 191/223/255 px crops of the shipped models, a 1x1 and a 2x2 map.
GRIDS = [(12, 16, -0.5), (16, 16, -0.5), (14, 16, 7.5), (17, 8, 31.5), (1, 16, 95.0), (2, 16, 0.0)]
WINDOWS = [0.42, 0.0]  # the tracking decoder and the re-detection decoder
PENALTY_K, SIZE_LR = 0.06, 0.3


def reference_decode(
    n: int,
    stride: float,
    offset: float,
    penalty_k: float,
    window_influence: float,
    size_lr: float,
    cls: Any,
    loc: Any,
    target_w: float,
    target_h: float,
) -> tuple[float, ...]:
    """The plain maths: (cx, cy, w, h, peak, lr)."""

    def change(r: Any) -> Any:
        return np.maximum(r, 1.0 / r)

    def sz(w: Any, h: Any) -> Any:
        pad = (np.asarray(w) + np.asarray(h)) * 0.5
        return np.sqrt(np.maximum((np.asarray(w) + pad) * (np.asarray(h) + pad), 1e-12))

    coords = offset + stride * np.arange(n, dtype=np.float64)
    px, py = np.meshgrid(coords, coords)
    han = np.hanning(n) if n > 1 else np.ones(1)
    window = np.outer(han, han)
    window /= max(float(window.max()), 1e-12)
    score = np.asarray(cls, dtype=np.float64).reshape(n, n)
    d = np.asarray(loc, dtype=np.float64).reshape(4, n, n)
    x1 = px - d[0]
    y1 = py - d[1]
    x2 = px + d[2]
    y2 = py + d[3]
    w = np.maximum(x2 - x1, 1e-6)
    h = np.maximum(y2 - y1, 1e-6)
    s_c = change(sz(w, h) / sz(max(target_w, 1e-6), max(target_h, 1e-6)))
    r_c = change((max(target_w, 1e-6) / max(target_h, 1e-6)) / (w / h))
    penalty = np.exp(-(r_c * s_c - 1.0) * penalty_k)
    pscore = penalty * score
    pscore = pscore * (1.0 - window_influence) + window * window_influence
    i, j = np.unravel_index(int(np.argmax(pscore)), pscore.shape)
    lr = float(np.clip(penalty[i, j] * score[i, j] * size_lr, 0.0, 1.0))
    return (
        float((x1[i, j] + x2[i, j]) / 2.0),
        float((y1[i, j] + y2[i, j]) / 2.0),
        float(w[i, j]),
        float(h[i, j]),
        float(score[i, j]),
        lr,
    )


def same(prop: Proposal, ref: tuple[float, ...]) -> bool:
    """Bit-for-bit equal, NaN included (NaN != NaN as floats)."""
    got = np.array(dataclasses.astuple(prop), dtype=np.float64)
    want = np.array(ref, dtype=np.float64)
    return got.tobytes() == want.tobytes() or bool(np.array_equal(got, want, equal_nan=True))


def check(dec: MapDecoder, grid: tuple[int, float, float], cls: Any, loc: Any, tw: float, th: float) -> None:
    n, stride, offset = grid
    ref = reference_decode(n, stride, offset, dec.penalty_k, dec.window_influence, dec.size_lr, cls, loc, tw, th)
    prop = dec.decode(cls, loc, tw, th)
    assert same(prop, ref), f"grid {grid}, window {dec.window_influence}, target {tw}x{th}: {prop} != {ref}"
    assert all(type(v) is float for v in dataclasses.astuple(prop))  # no numpy scalars or buffer views escape


def realistic_maps(n: int, stride: float, offset: float, rng: np.random.Generator) -> Iterator[tuple[Any, Any, float, float]]:
    """Maps shaped like a trained head's: a Gaussian peak on the target, a weaker distractor, noise;
    loc = distances to a box around the target (with some error), float32 in the contract's shapes."""
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    for _ in range(40):
        ty, tx = rng.uniform(0, n - 1, 2)
        dy, dx = rng.uniform(0, n - 1, 2)
        cls = 0.9 * np.exp(-((yy - ty) ** 2 + (xx - tx) ** 2) / 3.0)
        cls += rng.uniform(0.2, 0.8) * np.exp(-((yy - dy) ** 2 + (xx - dx) ** 2) / 2.0)
        cls = np.clip(cls + rng.uniform(0, 0.05, (n, n)), 0, 1)
        bw, bh = rng.uniform(10, 120, 2)
        cx, cy = offset + stride * tx, offset + stride * ty
        px, py = offset + stride * xx, offset + stride * yy
        loc = np.stack([px - (cx - bw / 2), py - (cy - bh / 2), (cx + bw / 2) - px, (cy + bh / 2) - py])
        loc += rng.normal(0, 3, loc.shape)
        tw, th = bw * rng.uniform(0.7, 1.4), bh * rng.uniform(0.7, 1.4)
        yield cls.astype(np.float32).reshape(1, 1, n, n), loc.astype(np.float32).reshape(1, 4, n, n), float(tw), float(th)


@pytest.mark.parametrize("window", WINDOWS)
@pytest.mark.parametrize("grid", GRIDS)
def test_random_maps_match_reference(grid: tuple[int, float, float], window: float) -> None:
    n = grid[0]
    dec = MapDecoder(*grid, PENALTY_K, window, SIZE_LR)
    rng = np.random.default_rng(n * 100 + int(window * 100))
    for k in range(60):
        dtype = np.float32 if k % 2 else np.float64
        cls = rng.uniform(0, 1, (1, 1, n, n)).astype(dtype)
        loc = rng.uniform(-20, 80, (1, 4, n, n)).astype(dtype)  # negative: inverted boxes, clamped to 1e-6
        tw, th = (float(v) for v in rng.uniform(0, 150, 2))
        check(dec, grid, cls, loc, tw, th)  # one decoder reused: no state leaks from frame to frame


@pytest.mark.parametrize("window", WINDOWS)
@pytest.mark.parametrize("grid", GRIDS[:4])
def test_realistic_maps_match_reference(grid: tuple[int, float, float], window: float) -> None:
    dec = MapDecoder(*grid, PENALTY_K, window, SIZE_LR)
    rng = np.random.default_rng(7)
    for cls, loc, tw, th in realistic_maps(*grid, rng):
        check(dec, grid, cls, loc, tw, th)


@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning", "ignore:invalid value:RuntimeWarning")
@pytest.mark.parametrize("window", WINDOWS)
def test_degenerate_maps_match_reference(window: float) -> None:
    grid = (12, 16, -0.5)
    n = grid[0]
    dec = MapDecoder(*grid, PENALTY_K, window, SIZE_LR)
    rng = np.random.default_rng(3)
    loc = rng.uniform(5, 40, (4, n, n))
    cases: list[tuple[Any, Any, float, float]] = [
        (np.full((n, n), 0.5), loc, 30.0, 30.0),  # all tied: the first location of the best pscore
        (np.zeros((n, n)), loc, 30.0, 30.0),  # nothing at all: the window alone decides
        (np.ones((n, n)), np.full((4, n, n), 10.0), 20.0, 20.0),  # every proposal is the same box
        (rng.uniform(0, 1, (n, n)), np.zeros((4, n, n)), 0.0, 0.0),  # zero-size boxes and target
        (rng.uniform(0, 1, (n, n)), np.full((4, n, n), 1e7), 1e-9, 1e9),  # huge boxes, absurd target
        (rng.uniform(0, 1, n * n).tolist(), loc.tolist(), 25.0, 60.0),  # plain lists, flat
        (rng.uniform(0, 1, (n, n)).astype(np.float16), loc.astype(np.float16), 25.0, 60.0),
        (rng.integers(0, 2, (n, n)), rng.integers(0, 50, (4, n, n)), 25.0, 60.0),
    ]
    nan_cls = rng.uniform(0, 1, (n, n))
    nan_cls[3, 4] = np.nan
    cases.append((nan_cls, loc, 30.0, 30.0))
    inf_loc = loc.copy()
    inf_loc[2, 5, 6] = np.inf
    inf_loc[0, 7, 1] = -np.inf
    cases.append((rng.uniform(0, 1, (n, n)), inf_loc, 30.0, 30.0))
    nan_loc = loc.copy()
    nan_loc[1, 2, 2] = np.nan
    cases.append((rng.uniform(0, 1, (n, n)), nan_loc, 30.0, 30.0))
    for cls, loc_, tw, th in cases:
        check(dec, grid, cls, loc_, tw, th)


def test_decode_finds_the_peak_box() -> None:
    """Behaviour, not just equivalence: a lone peak's box comes back in crop pixels."""
    n, stride, offset = 12, 16, -0.5
    for window in WINDOWS:
        dec = MapDecoder(n, stride, offset, PENALTY_K, window, SIZE_LR)
        cls = np.zeros((1, 1, n, n), np.float32)
        cls[0, 0, 5, 6] = 0.8
        loc = np.empty((1, 4, n, n), np.float32)
        loc[0] = np.array([10.0, 20.0, 30.0, 40.0])[:, None, None]  # left, top, right, bottom
        prop = dec.decode(cls, loc, 40.0, 60.0)  # the proposal's own size: no penalty
        px, py = offset + 6 * stride, offset + 5 * stride
        assert (prop.cx, prop.cy, prop.w, prop.h) == (px + 10.0, py + 10.0, 40.0, 60.0)
        assert prop.peak == pytest.approx(0.8) and prop.lr == pytest.approx(0.8 * SIZE_LR)


def test_wrong_map_size_and_bad_grid_are_refused() -> None:
    dec = MapDecoder(12, 16, -0.5, PENALTY_K, 0.42, SIZE_LR)
    with pytest.raises(ValueError):
        dec.decode(np.zeros((1, 1, 16, 16), np.float32), np.zeros((1, 4, 12, 12), np.float32), 30.0, 30.0)
    with pytest.raises(TrackerError, match="score_size"):
        MapDecoder(0, 16, 0.0, PENALTY_K, 0.42, SIZE_LR)


def test_decode_box_orders_corners() -> None:
    prop = decode_box(np.array([[50.0, 40.0, 10.0, 20.0]], np.float32))
    assert (prop.cx, prop.cy, prop.w, prop.h, prop.peak, prop.lr) == (30.0, 30.0, 40.0, 20.0, 1.0, 1.0)


def test_shipped_model_maps_match_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every map the shipped BOBBY2 model gives on a real clip (tracking and, forced, re-detection)
    decodes exactly as the plain maths does."""
    try:
        tracker = build_bobby2("bobby2")
    except TrackerUnavailable as exc:
        pytest.skip(str(exc))
    seq = load_got10k_sequence(shared_path("data", "sot", "bike1"))
    seen: list[tuple[MapDecoder, Any, Any, float, float, Proposal]] = []
    original = MapDecoder.decode

    def recording(self: MapDecoder, cls: Any, loc: Any, tw: float, th: float) -> Proposal:
        prop = original(self, cls, loc, tw, th)
        seen.append((self, np.array(cls), np.array(loc), tw, th, prop))
        return prop

    monkeypatch.setattr(MapDecoder, "decode", recording)
    def read(path: Any) -> np.ndarray:
        img = cv2.imread(str(path))
        assert img is not None, f"cannot read {path}"
        return img

    x, y, w, h = (float(v) for v in seq.boxes[0])
    tracker.init(read(seq.frame_paths[0]), (x, y, w, h))
    for path in seq.frame_paths[1:31]:
        tracker.update(read(path))
    monkeypatch.undo()  # from here on decode() is the real one again
    assert len(seen) == 30
    spec = tracker.spec
    redetect = MapDecoder(spec.score_size, spec.stride, spec.score_offset, seen[0][0].penalty_k, 0.0, seen[0][0].size_lr)
    grid = (spec.score_size, float(spec.stride), float(spec.score_offset))
    for dec, cls, loc, tw, th, prop in seen:
        ref = reference_decode(*grid, dec.penalty_k, dec.window_influence, dec.size_lr, cls, loc, tw, th)
        assert same(prop, ref)
        check(redetect, grid, cls, loc, tw, th)
