"""BOBBY2 runtime against real onnxruntime sessions of tiny contract-conforming models.

The toy models are exported from torch here (the test process may import torch; the runtime never
does). Their "network" is exact geometry: the target is the bright region of the search crop, the map
head's cls peaks at its centre and loc gives its edges, objectness is the crop's peak brightness times
how target-like (bright) the buffered exemplars are. So every pixel of crop geometry, buffer handling,
dropping and re-detection in the runtime shows up in the boxes it returns.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import shared_path

from tracker.base import TrackerError, TrackerUnavailable
from tracker.bobby2 import Bobby2Params, Bobby2Tracker, ModelFileError, build_bobby2, model_stem
from tracker.metrics import iou as box_iou
from tracker.model_io import METADATA_KEY, ModelSpec, model_paths

Z, X, STRIDE, BETA = 32, 64, 8, 4
SCORE = X // STRIDE
FEAT = (3, 2, 2)


def write_toy_model(directory: Path, head: str = "map", name: str = "toy") -> Path:
    """Export a toy BOBBY2 model pair (exemplar + track graph) under `directory`; returns the stem."""
    torch = pytest.importorskip("torch")
    onnx = pytest.importorskip("onnx")
    nn: Any = torch.nn

    class Exemplar(nn.Module):
        def forward(self, z):  # mean colour of 16x16 cells, 0..1
            return nn.functional.avg_pool2d(z / 255.0, 16)

    class Track(nn.Module):
        def forward(self, x, zbuf, zmask):
            b = x.mean(dim=1, keepdim=True) / 255.0  # [1,1,X,X]
            m = torch.clamp((b - 0.3) * 10.0, 0.0, 1.0)
            mass = m.sum() + 1e-6
            cs = torch.arange(X, dtype=torch.float32) + 0.5
            cx = (m * cs.view(1, 1, 1, X)).sum() / mass
            cy = (m * cs.view(1, 1, X, 1)).sum() / mass
            w = m.amax(dim=2).sum()
            h = m.amax(dim=3).sum()
            # Exemplar "target-likeness": bright exemplars count 1, dark (background) ones 0.
            e = torch.clamp((zbuf.mean(dim=(2, 3, 4)) - 0.1) * 6.0, 0.0, 1.0)  # [1, beta]
            like = (e * zmask).sum() / torch.clamp(zmask.sum(), min=1e-6)
            obj = (torch.clamp(b.amax(), 0.0, 1.0) * like).reshape(1)
            if head == "box":
                box = torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]).reshape(1, 4)
                return obj, box
            g = torch.arange(SCORE, dtype=torch.float32) * STRIDE + STRIDE / 2.0
            px = g.view(1, 1, 1, SCORE).expand(1, 1, SCORE, SCORE)
            py = g.view(1, 1, SCORE, 1).expand(1, 1, SCORE, SCORE)
            cls = torch.exp(-((px - cx) ** 2 + (py - cy) ** 2) / (2.0 * STRIDE**2))
            loc = torch.cat([px - (cx - w / 2), py - (cy - h / 2), (cx + w / 2) - px, (cy + h / 2) - py], dim=1)
            return obj, cls, loc

    spec = ModelSpec(
        variant="toy",
        head=head,  # type: ignore[arg-type]
        exemplar_size=Z,
        search_size=X,
        beta=BETA,
        feature_shape=FEAT,
        context_amount=0.5,
        stride=STRIDE,
        score_size=SCORE,
        score_offset=STRIDE / 2.0,
    )
    stem = directory / f"{name}_{head}"
    ex_path, tr_path = model_paths(stem)
    z = torch.zeros(1, 3, Z, Z)
    x = torch.zeros(1, 3, X, X)
    zbuf = torch.zeros(1, BETA, *FEAT)
    zmask = torch.zeros(1, BETA)
    outs = ["obj", "box"] if head == "box" else ["obj", "cls", "loc"]
    torch.onnx.export(Exemplar(), (z,), str(ex_path), input_names=["z"], output_names=["zf"], opset_version=17, dynamo=False)
    torch.onnx.export(
        Track(), (x, zbuf, zmask), str(tr_path), input_names=["x", "zbuf", "zmask"], output_names=outs, opset_version=17, dynamo=False
    )
    for p in (ex_path, tr_path):
        m = onnx.load(str(p))
        entry = m.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, spec.to_json()
        onnx.save(m, str(p))
    return stem


def scene(center: tuple[float, float] | None, size: tuple[float, float] = (40, 30), value: int = 255, shape=(480, 640)) -> np.ndarray:
    """A dark frame with one bright rectangle (the target) centred at `center` (None = no target)."""
    f = np.full((*shape, 3), 20, np.uint8)
    if center is not None:
        cx, cy = center
        w, h = size
        x0, y0 = int(round(cx - w / 2)), int(round(cy - h / 2))
        f[max(y0, 0) : max(y0 + int(h), 0), max(x0, 0) : max(x0 + int(w), 0)] = value
    return f


def box_of(center: tuple[float, float], size: tuple[float, float] = (40, 30)) -> tuple[float, float, float, float]:
    cx, cy = center
    x0, y0 = round(cx - size[0] / 2), round(cy - size[1] / 2)
    return (float(x0), float(y0), float(size[0]), float(size[1]))


def iou(a, b) -> float:
    """IoU of two (x, y, w, h) boxes, by the evaluation's own `tracker.metrics.iou`."""
    return float(box_iou(np.array([a], dtype=np.float64), np.array([b], dtype=np.float64))[0])


@pytest.fixture(scope="module")
def toy_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("toy_models")
    write_toy_model(d, "map")
    write_toy_model(d, "box")
    return d


def make(toy_dir: Path, head: str = "map", **kw) -> Bobby2Tracker:
    return Bobby2Tracker(Bobby2Params(model=toy_dir / f"toy_{head}", **kw))


@pytest.mark.parametrize("head", ["map", "box"])
def test_follows_a_moving_target(toy_dir, head):
    t = make(toy_dir, head)
    c = (200.0, 150.0)
    t.init(scene(c), box_of(c))
    for k in range(1, 40):
        c = (200.0 + 6 * k, 150.0 + 3 * k)
        r = t.update(scene(c))
        assert r.present and r.score > 0.9
        assert iou(r.box, box_of(c)) > 0.85, (k, r.box, box_of(c))
    assert set(t.last_timings) == {"crop", "preprocess", "inference", "postprocess", "buffer"}
    assert t.spec.head == head


def test_crop_at_border_is_centred_and_padded(toy_dir):
    t = make(toy_dir)
    # Target touching the top-left corner: the exemplar crop must stay square and centred on it.
    frame = scene((20.0, 15.0))
    t.init(frame, (0.0, 0.0, 40.0, 30.0))
    crop = t._z.crop.astype(np.float64).mean(axis=2)
    ys, xs = np.nonzero(crop > 128)
    assert abs(xs.mean() + 0.5 - Z / 2) < 1.0 and abs(ys.mean() + 0.5 - Z / 2) < 1.0
    assert np.allclose(t._z.crop[0, 0], 20, atol=1)  # padded with the frame's mean colour, not clipped
    # Slide along the border and into the corner: boxes must stay exact.
    for k in range(1, 15):
        c = (20.0 + 4 * k, 15.0)
        r = t.update(scene(c))
        assert r.present and iou(r.box, box_of(c)) > 0.85, (k, r.box)
    for k in range(1, 15):
        c = (76.0 - 4 * k, 15.0)
        r = t.update(scene(c))
        assert r.present and iou(r.box, box_of(c)) > 0.85, (k, r.box)
        assert r.box[0] >= 0 and r.box[1] >= 0


def test_drops_every_eta_th_frame_with_constant_velocity(toy_dir):
    t = make(toy_dir, eta=3)
    c = (100.0, 200.0)
    t.init(scene(c), box_of(c))
    dropped = []
    for k in range(1, 16):
        c = (100.0 + 5 * k, 200.0)
        r = t.update(scene(c))
        dropped.append(t.last_timings.get("dropped", 0.0) == 1.0)
        assert iou(r.box, box_of(c)) > 0.8, (k, r.box)  # the prediction keeps up with the motion
    assert [k for k, d in enumerate(dropped, start=1) if d] == [3, 6, 9, 12, 15]


def test_no_dropping_by_default_and_while_lost(toy_dir):
    t = make(toy_dir, eta=2)
    t.init(scene((300.0, 200.0)), box_of((300.0, 200.0)))
    flags = []
    for _ in range(6):
        t.update(scene(None))
        flags.append(t.last_timings.get("dropped", 0.0))
    assert flags == [0.0] * 6  # frame 1 tracked -> lost; a lost target is never dropped
    t2 = make(toy_dir)
    t2.init(scene((300.0, 200.0)), box_of((300.0, 200.0)))
    for _ in range(6):
        t2.update(scene((300.0, 200.0)))
        assert "dropped" not in t2.last_timings


class FakeTimer:
    """Each reading advances 10 ms: a tracked frame (6 readings) then 'takes' 50 ms."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 0.010
        return self.t


@pytest.mark.parametrize(("budget", "expected"), [(20.0, [0, 1, 0, 1, 0, 1, 0, 1]), (1000.0, [0] * 8)])
def test_adaptive_dropping_after_an_overrun(toy_dir, budget, expected):
    t = Bobby2Tracker(Bobby2Params(model=toy_dir / "toy_map", drop_budget_ms=budget), timer=FakeTimer())
    c = (300.0, 200.0)
    t.init(scene(c), box_of(c))
    got = []
    for _ in range(8):
        t.update(scene(c))
        got.append(int(t.last_timings.get("dropped", 0.0)))
    assert got == expected


# The re-detection geometry tests teleport the target across the frame, which the re-lock gate
# (tests/test_bobby2_relock.py) rightly refuses: they switch its motion check and confirmation off.
NO_GATE: dict[str, Any] = {"relock_motion_base": None, "relock_confirm": 1}


def test_redetection_widens_then_relocks(toy_dir):
    t = make(toy_dir, redetect_patience=0, redetect_min_target_px=0.0, **NO_GATE)
    c = (120.0, 100.0)
    t.init(scene(c), box_of(c))
    for _ in range(3):
        assert t.update(scene(c)).present
    normal_side = t.search_side
    last_box = t.update(scene(c)).box
    sides = []
    for _ in range(4):  # target gone: absent, box frozen, search widening
        r = t.update(scene(None))
        assert not r.present and r.box == last_box
        sides.append(t.search_side)
    # The first absent frame was searched normally (not yet known lost); each one after, wider.
    assert sides[0] == pytest.approx(normal_side, rel=0.01)
    assert all(b > a for a, b in zip(sides, sides[1:], strict=False))
    far = (560.0, 400.0)  # reappears far away, outside the normal search window
    found = None
    for k in range(20):
        r = t.update(scene(far))
        if r.present:
            found = k
            break
        assert t.search_side <= 640.0 + 1e-6
    assert found is not None, "never re-detected"
    assert iou(r.box, box_of(far)) > 0.6
    for _ in range(6):  # back to the normal window: the size estimate sharpens again
        r = t.update(scene(far))
    assert r.present and iou(r.box, box_of(far)) > 0.85
    assert t.search_side == pytest.approx(normal_side, rel=0.1)
    assert t.lost_frames == 0


def test_refresh_only_from_confident_frames_and_real_fifo(toy_dir):
    t = make(toy_dir, xi=3, anchor_slots=1)  # the paper's layout: slot 0 pinned, three rotating
    c = (320.0, 240.0)
    t.init(scene(c), box_of(c))
    init_feat = t.buffer.zbuf[0, 0].copy()
    # Dim target: present (objectness ~0.7) but not confident enough (< 0.8) -> never refreshed.
    for _ in range(7):
        r = t.update(scene(c, value=180))
        assert r.present and r.score < 0.8
    assert t.buffer.refresh_count == 0 and t.buffer.filled == 1
    # Confident frames with a growing target: the pending refresh happens at once, then every 3 frames.
    feats = []
    for k in range(7):
        size = (40 + 4 * k, 30 + 3 * k)
        t.update(scene(c, size=size))
        if t.buffer.frames_since_refresh == 0:
            feats.append(t.buffer.zbuf[0, 1].copy())
    assert t.buffer.refresh_count == 3 and t.buffer.filled == 4
    np.testing.assert_array_equal(t.buffer.zbuf[0, 0], init_feat)  # slot 0 pinned
    # Real shift: newest in slot 1, then older ones, all distinct (not one slot copied into all).
    np.testing.assert_array_equal(t.buffer.zbuf[0, 1], feats[2])
    np.testing.assert_array_equal(t.buffer.zbuf[0, 2], feats[1])
    np.testing.assert_array_equal(t.buffer.zbuf[0, 3], feats[0])
    assert not np.array_equal(feats[0], feats[1])


def test_frame_counter_and_buffer_reset_between_sequences(toy_dir):
    t = make(toy_dir, xi=4)
    c = (200.0, 200.0)
    t.init(scene(c), box_of(c))
    for _ in range(6):
        t.update(scene(c))
    assert t.buffer.refresh_count == 1 and t.buffer.frames_since_refresh == 2 and t.frame_index == 6
    d = (400.0, 300.0)
    t.init(scene(d, size=(60, 50)), box_of(d, (60, 50)))  # a new sequence
    # the init exemplar fills the anchor slots (2 by default) and nothing else
    assert t.frame_index == 0 and t.buffer.filled == t.params.anchor_slots == 2 and t.buffer.refresh_count == 0
    counts = []
    for _ in range(4):
        t.update(scene(d, size=(60, 50)))
        counts.append(t.buffer.refresh_count)
    assert counts == [0, 0, 0, 1]  # the first refresh of the new sequence comes after xi frames, not 2


def test_beta_max_limits_the_slots_used(toy_dir):
    t = make(toy_dir, xi=1, beta_max=2)
    c = (200.0, 200.0)
    t.init(scene(c), box_of(c))
    for _ in range(5):
        t.update(scene(c))
    assert t.buffer.filled == 2 and t.buffer.zmask[0].tolist() == [1.0, 1.0, 0.0, 0.0]
    with pytest.raises(TrackerError, match="beta_max"):
        make(toy_dir, beta_max=BETA + 1)


def test_bad_use_is_a_clear_error(toy_dir):
    t = make(toy_dir)
    with pytest.raises(TrackerError, match="before init"):
        t.update(scene(None))
    with pytest.raises(TrackerError, match="uint8"):
        t.init(np.zeros((10, 10), np.float32), (1, 1, 2, 2))
    with pytest.raises(TrackerError, match="outside"):
        t.init(scene(None), (700.0, 10.0, 5.0, 5.0))


def test_missing_and_malformed_models(tmp_path, toy_dir):
    with pytest.raises(TrackerUnavailable, match=r"nothing\.exemplar\.onnx.*tu3-follow"):
        Bobby2Tracker(Bobby2Params(model=tmp_path / "nothing"))
    with pytest.raises(TrackerUnavailable, match="unknown BOBBY2 variant"):
        model_stem("bobby3")
    with pytest.raises(TrackerUnavailable, match=r"bobby2_pi\.exemplar\.onnx.*tu3-follow export"):
        model_stem("bobby2", models_dir=tmp_path)
    onnx = pytest.importorskip("onnx")
    stem = tmp_path / "nometa"
    for src, dst in zip(model_paths(toy_dir / "toy_map"), model_paths(stem), strict=True):
        m = onnx.load(str(src))
        del m.metadata_props[:]
        onnx.save(m, str(dst))
    with pytest.raises(ModelFileError, match=r"nometa\.track\.onnx.*bobby2"):
        Bobby2Tracker(Bobby2Params(model=stem))
    stem2 = tmp_path / "wrongsize"
    for src, dst in zip(model_paths(toy_dir / "toy_map"), model_paths(stem2), strict=True):
        m = onnx.load(str(src))
        spec = json.loads(m.metadata_props[0].value)
        spec["search_size"] = 96
        m.metadata_props[0].value = json.dumps(spec)
        onnx.save(m, str(dst))
    with pytest.raises(ModelFileError, match=r"input 'x' has shape"):
        Bobby2Tracker(Bobby2Params(model=stem2))


def test_params_are_validated():
    with pytest.raises(TrackerError, match="eta"):
        Bobby2Params(eta=1)
    with pytest.raises(TrackerError, match="presence_threshold"):
        Bobby2Params(presence_threshold=1.5)
    with pytest.raises(TrackerError, match="threads"):
        Bobby2Params(threads=0)
    p = Bobby2Params(eta=0)
    assert p.drop_interval == 0 and dataclasses.replace(p, eta=5).drop_interval == 5


# ------------------------------------------------------------------ shipped model on a real clip
@pytest.mark.shared
@pytest.mark.parametrize("variant", ["bobby2", "bobby2-int8"])
def test_shipped_model_tracks_a_real_clip(variant):
    import cv2

    try:
        tracker = build_bobby2(variant, threads=1)
    except TrackerUnavailable as exc:
        pytest.skip(f"shipped model not there yet: {exc}")
    clip = shared_path("data", "sot", "car16_1")
    gt = np.loadtxt(clip / "groundtruth.txt", delimiter=",")
    frames = sorted(clip.glob("*.jpg"))[:40]
    def read(path: Path) -> np.ndarray:
        img = cv2.imread(str(path))
        assert img is not None, path
        return img

    tracker.init(read(frames[0]), tuple(gt[0]))
    ious = []
    for i, path in enumerate(frames[1:], start=1):
        r = tracker.update(read(path))
        assert 0.0 <= r.score <= 1.0
        if np.all(np.isfinite(gt[i])):
            ious.append(iou(r.box, gt[i]))
    assert set(tracker.last_timings) >= {"crop", "preprocess", "inference", "postprocess", "buffer"}
    # A car on an open road for 40 frames: a working tracker keeps overlapping it.
    assert float(np.mean(ious)) > 0.4, ious


def test_relock_needs_the_stricter_threshold(toy_dir):
    t = make(toy_dir, relock_threshold=0.8)
    c = (320.0, 240.0)
    t.init(scene(c), box_of(c))
    t.update(scene(c))
    t.update(scene(None))
    assert t.lost_frames == 1
    for _ in range(8):  # a dim look-alike (objectness ~0.7) passes presence (0.5) but not re-lock (0.8)
        r = t.update(scene(c, value=180))
        assert not r.present
    r = t.update(scene(c))
    assert r.present and t.lost_frames == 0
    r = t.update(scene(c, value=180))  # once locked, the normal presence threshold applies again
    assert r.present


def test_build_bobby2_honours_a_model_in_params(toy_dir):
    t = build_bobby2("bobby2", threads=1, params=Bobby2Params(model=toy_dir / "toy_map", xi=3))
    assert t.name == "bobby2" and t.params.xi == 3 and t.track_path == toy_dir / "toy_map.track.onnx"
    with pytest.raises(TrackerUnavailable, match="unknown BOBBY2 variant"):
        build_bobby2("bobby9", params=Bobby2Params(model=toy_dir / "toy_map"))


def test_drop_after_refresh_amortises_the_exemplar_run(toy_dir):
    t = make(toy_dir, xi=3, drop_after_refresh=True)
    c = (300.0, 200.0)
    t.init(scene(c), box_of(c))
    refreshed, dropped = [], []
    for _ in range(12):
        before = t.buffer.refresh_count
        t.update(scene(c))
        refreshed.append(t.buffer.refresh_count > before)
        dropped.append(t.last_timings.get("dropped", 0.0) == 1.0)
    # tracked frames count towards xi: refresh on tracked frames 3, 6, 9, ... each followed by a drop
    assert [k for k, r in enumerate(refreshed, 1) if r] == [3, 7, 11]
    assert [k for k, d in enumerate(dropped, 1) if d] == [4, 8, 12]


def test_redetection_waits_patience_and_keeps_the_target_visible(toy_dir):
    t = make(toy_dir, redetect_patience=3, redetect_min_target_px=10.0)
    c = (320.0, 240.0)
    t.init(scene(c), box_of(c))
    t.update(scene(c))
    sides = []
    for _ in range(12):
        t.update(scene(None))
        sides.append(t.search_side)
    normal = sides[0]  # the frame that noticed the loss was searched normally
    # ...then 3 patient frames at the normal size, then 1.5x per frame...
    assert sides[:4] == pytest.approx([normal] * 4, rel=1e-9)
    assert sides[4] == pytest.approx(normal * 1.5, rel=1e-9)
    # ...capped where the ~40-px target would be 10 px in the 64-px crop: side 40 * 64 / 10 = 256.
    assert max(sides) == pytest.approx(256.0, rel=0.01)
    for _ in range(10):  # back where it was: found again within one scan of the frame
        r = t.update(scene(c))
        if r.present:
            break
    assert r.present and iou(r.box, box_of(c)) > 0.6


def test_redetection_scans_the_frame_when_the_target_is_small(toy_dir):
    t = make(toy_dir, redetect_patience=0, redetect_min_target_px=10.0, **NO_GATE)
    c = (320.0, 240.0)
    t.init(scene(c), box_of(c))
    t.update(scene(c))
    for _ in range(4):  # lost: the window grows to its cap (40 * 64 / 10 = 256 px) around (320, 240)
        t.update(scene(None))
    centres = set()
    far = (600.0, 440.0)  # outside that window; the scan must reach it
    for _ in range(12):
        r = t.update(scene(far))
        centres.add((round(t.search_center[0]), round(t.search_center[1])))
        assert t.search_side == pytest.approx(256.0, rel=0.01)
        if t.gate.candidate is not None:
            break
    assert t.gate.candidate is not None, "the scan never reached the target"
    assert len(centres) > 1
    r = t.update(scene(far))  # a scan's sighting is looked at closely (normal window) before re-locking
    assert r.present and t.search_side < 256.0
    for _ in range(6):
        r = t.update(scene(far))
    assert r.present and iou(r.box, box_of(far)) > 0.85


@pytest.mark.shared
def test_shipped_model_reports_a_cut_away_and_finds_the_target_again():
    """Real footage: car16_2, then 30 frames of another clip (target gone), then car16_2 again."""
    import cv2

    try:
        tracker = build_bobby2("bobby2", threads=1)
    except TrackerUnavailable as exc:
        pytest.skip(f"shipped model not there yet: {exc}")
    from tracker.datasets import open_dataset

    car, other = open_dataset(shared_path("data", "sot"), ["car16_2", "building5"])
    first = car.read_frame(0)
    size = (first.shape[1], first.shape[0])
    tracker.init(first, tuple(car.boxes[0]))
    for i in range(1, 40):
        assert tracker.update(car.read_frame(i)).present
    absent = [not tracker.update(cv2.resize(other.read_frame(j), size)).present for j in range(30)]
    assert sum(absent) >= 25, absent  # the tracker says the target is gone
    found = None
    for k, i in enumerate(range(70, 130)):
        r = tracker.update(car.read_frame(i))
        if r.present and iou(r.box, car.boxes[i]) > 0.5:
            found = k
            break
    assert found is not None and found < 30, "not re-detected within 30 frames of its return"
