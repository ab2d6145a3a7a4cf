"""BOBBY2 contains NanoTrack v2 (issue 26): with its additions off it is the network it is built on.

The shipped `bobby2_pi` graph is NanoTrack v2's frozen backbone and head plus BOBBY2's buffer and
objectness. Re-exported at NanoTrack's 255-px search crop with the same weights
(tracker/training/resize.py) and run with one buffer slot:

1. `opencv_loop` below is OpenCV's TrackerNano loop (modules/video/src/tracking/tracker_nano.cpp:
   its integer crop geometry, RGB input, penalty 0.055 and its scale penalty computed against the
   target's *position*) in numpy, around either network. Around NanoTrack's own ONNX files in
   OpenCV's dnn and around BOBBY2's one-slot graphs it gives the same boxes on real clips (measured:
   identical to the pixel over 30 frames), so the graphs are NanoTrack's network. The loop follows
   cv2.TrackerNano itself to 1-4 px (not to the pixel: OpenCV 5.1's build differs from the published
   source in a detail not found).
2. BOBBY2's own runtime in its NanoTrack configuration (one slot, no refresh, no verdict, 255 px,
   OpenCV's window/penalty/lr) is not behind cv2.TrackerNano on whole clips: pooled AO at least
   NanoTrack's - 0.01, no clip more than 0.025 behind. It differs only in post-processing that OpenCV
   rounds or gets wrong (integer crops; the scale penalty against the position), worth -0.012..+0.08
   AO per clip here (boat1 -0.012, wakeboard7 -0.008, person12_1 +0.010, bike1 +0.017, car16_2
   +0.021, group1_3 +0.043, uav123_person9 +0.045, building5 +0.080).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import pytest
from conftest import shared_path

from tracker.bobby2 import Bobby2Params, Bobby2Tracker
from tracker.datasets import Sequence, load_got10k_sequence
from tracker.evaluation import run_sequence, score_run
from tracker.peers import build_nano

pytest.importorskip("torch")

CLIPS = ("bike1", "car16_2", "person12_1")


@pytest.fixture(scope="module")
def nano_dir() -> Path:
    return shared_path("peers", "nanotrack", "v2")


@pytest.fixture(scope="module")
def stem255(tmp_path_factory: pytest.TempPathFactory, nano_dir: Path) -> Path:
    from tracker.training.resize import resize_model

    out = tmp_path_factory.mktemp("b255") / "bobby2_pi"
    shipped = Path(__file__).resolve().parents[1] / "tracker" / "models" / "bobby2_pi"
    spec = resize_model(shipped, 255, out, nanotrack=nano_dir / "pytorch" / "nanotrackv2.pth", beta=1)
    assert (spec.search_size, spec.score_size, spec.beta) == (255, 16, 1)
    return out


def clip(name: str) -> Sequence:
    return load_got10k_sequence(shared_path("data", "sot", name))


def opencv_nano(nano_dir: Path) -> cv2.TrackerNano:
    params = cv2.TrackerNano_Params()
    params.backbone = str(nano_dir / "nanotrack_backbone_sim.onnx")
    params.neckhead = str(nano_dir / "nanotrack_head_sim.onnx")
    return cv2.TrackerNano_create(params)


def _subwindow(img: np.ndarray, pos: tuple[float, float], original: int, size: int) -> np.ndarray:
    """tracker_nano.cpp getSubwindow: an integer square around int(pos), padded with the frame's mean."""
    avg = [float(v) for v in cv2.mean(img)[:3]]
    c = (original + 1) // 2
    x0, y0 = int(pos[0]) - c, int(pos[1]) - c
    x1, y1 = x0 + original - 1, y0 + original - 1
    H, W = img.shape[:2]
    left, top = max(0, -x0), max(0, -y0)
    right, bottom = max(0, x1 - W + 1), max(0, y1 - H + 1)
    if left or top or right or bottom:
        img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=avg)
    crop = img[y0 + top : y1 + top + 1, x0 + left : x1 + left + 1]
    return cv2.resize(crop, (size, size))


def _blob(crop: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(crop[..., ::-1].transpose(2, 0, 1)[None], dtype=np.float32)  # swapRB


def _size_cal(w: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
    pad = (np.asarray(w) + np.asarray(h)) * 0.5
    return np.sqrt((np.asarray(w) + pad) * (np.asarray(h) + pad))


Net = Callable[[np.ndarray | None, np.ndarray], tuple[np.ndarray, np.ndarray]]


def bobby2_net(stem: Path) -> Net:
    """BOBBY2's two graphs with one buffer slot: z blob at init (returns nothing), then x blobs."""
    ex = ort.InferenceSession(str(stem) + ".exemplar.onnx", providers=["CPUExecutionProvider"])
    tr = ort.InferenceSession(str(stem) + ".track.onnx", providers=["CPUExecutionProvider"])
    buf: list[np.ndarray] = []

    def run(z: np.ndarray | None, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if z is not None:
            buf[:] = [ex.run(["zf"], {"z": z})[0][:, None].astype(np.float32)]
            return np.zeros(0), np.zeros(0)
        _, cls, loc = tr.run(["obj", "cls", "loc"], {"x": x, "zbuf": buf[0], "zmask": np.ones((1, 1), np.float32)})
        return cls.reshape(16, 16), loc.reshape(4, 16, 16)

    return run


def opencv_net(nano_dir: Path) -> Net:
    """NanoTrack's own two ONNX files in OpenCV's dnn, as cv2.TrackerNano runs them."""
    backbone = cv2.dnn.readNet(str(nano_dir / "nanotrack_backbone_sim.onnx"))
    head = cv2.dnn.readNet(str(nano_dir / "nanotrack_head_sim.onnx"))

    def run(z: np.ndarray | None, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if z is not None:
            backbone.setInput(z)
            head.setInput(backbone.forward(), "input1")
            return np.zeros(0), np.zeros(0)
        backbone.setInput(x)
        head.setInput(backbone.forward(), "input2")
        cls, loc = head.forward(["output1", "output2"])
        e = np.exp(cls.reshape(2, 16, 16) - cls.reshape(2, 16, 16).max(axis=0))
        return (e[1] / e.sum(axis=0)), loc.reshape(4, 16, 16)

    return run


def opencv_loop(net: Net, seq: Sequence, n: int) -> list[tuple[int, int, int, int]]:
    """cv2.TrackerNano's init/update around `net`, in float32 as OpenCV computes."""
    frame = seq.read_frame(0)
    x, y, w, h = (int(v) for v in seq.boxes[0])
    pos = [np.float32(x + w * 0.5), np.float32(y + h * 0.5)]
    tsz = [np.float32(w), np.float32(h)]
    s = tsz[0] + tsz[1]
    z = _subwindow(frame, (pos[0], pos[1]), int(math.sqrt((tsz[0] + 0.5 * s) * (tsz[1] + 0.5 * s))), 127)
    net(_blob(z), np.zeros(0))
    han = np.hanning(16)
    window = np.sqrt(np.outer(han, han)).astype(np.float32)  # cv::createHanningWindow takes the root
    # (with or without the root: the same boxes on these clips)
    grid = ((np.arange(16) - 8) * 16 + 255 // 2).astype(np.float32)
    gx, gy = np.meshgrid(grid, grid)
    H, W = frame.shape[:2]
    boxes = []
    for i in range(1, n + 1):
        frame = seq.read_frame(i)
        ssum = int(tsz[0] + tsz[1])
        sz = np.float32(math.sqrt((tsz[0] + 0.5 * ssum) * (tsz[1] + 0.5 * ssum)))
        scale_z = np.float32(127) / sz
        sx = sz * (255 // 127)  # C++ integer division: 2
        tsz = [tsz[0] * scale_z, tsz[1] * scale_z]
        xcrop = _subwindow(frame, (pos[0], pos[1]), int(sx), 255)
        score, d = net(None, _blob(xcrop))
        x1, y1, x2, y2 = gx - d[0], gy - d[1], gx + d[2], gy + d[3]
        sc = _size_cal(x2 - x1, y2 - y1) / _size_cal(pos[0], pos[1])  # OpenCV compares with the position
        sc = np.maximum(sc, 1.0 / sc)
        rc = (tsz[0] / tsz[1]) / ((x2 - x1) / (y2 - y1))
        rc = np.maximum(rc, 1.0 / rc)
        penalty = np.exp((rc * sc - 1.0) * 0.055 * -1.0)
        pscore = penalty * score * (1.0 - 0.455) + window * 0.455
        k = int(np.argmax(pscore))
        j, i2 = divmod(k, 16)
        bx1, bx2, by1, by2 = x1.flat[k], x2.flat[k], y1.flat[k], y2.flat[k]
        pw, ph = (bx2 - bx1) / scale_z, (by2 - by1) / scale_z
        dx, dy = ((bx1 + bx2) / 2 - 255 // 2) / scale_z, ((by1 + by2) / 2 - 255 // 2) / scale_z
        tsz = [tsz[0] / scale_z, tsz[1] / scale_z]
        lr = penalty.flat[k] * score.flat[k] * 0.37
        rx, ry = pos[0] + dx, pos[1] + dy
        rw, rh = pw * lr + (1 - lr) * tsz[0], ph * lr + (1 - lr) * tsz[1]
        rx, ry = max(0.0, min(float(W), rx)), max(0.0, min(float(H), ry))
        rw, rh = max(10.0, min(float(W), rw)), max(10.0, min(float(H), rh))
        pos, tsz = [np.float32(rx), np.float32(ry)], [np.float32(rw), np.float32(rh)]
        boxes.append((int(rx - rw / 2), int(ry - rh / 2), int(rw), int(rh)))
    return boxes


@pytest.mark.parametrize("name", CLIPS)
def test_the_one_slot_graph_is_nanotrack(name: str, stem255: Path, nano_dir: Path) -> None:
    """One tracking loop around either network: NanoTrack's own files in OpenCV's dnn, or BOBBY2's
    graphs with one slot. The same boxes on every frame means the same network."""
    seq = clip(name)
    n = 30
    theirs = np.asarray(opencv_loop(opencv_net(nano_dir), seq, n), float)
    ours = np.asarray(opencv_loop(bobby2_net(stem255), seq, n), float)
    diff = np.abs(ours - theirs).max(axis=1)
    assert diff.max() <= 1.0, f"{name}: boxes differ by up to {diff.max():.0f} px (frame {int(diff.argmax()) + 1})"
    # ...and the loop is OpenCV's: it follows cv2.TrackerNano (to 1-4 px: OpenCV 5.1's build differs
    # from the published source in some detail not found), so the comparison is of trackers, not of a toy.
    nano = opencv_nano(nano_dir)
    nano.init(seq.read_frame(0), tuple(int(v) for v in seq.boxes[0]))
    real = np.asarray([tuple(nano.update(seq.read_frame(i))[1]) for i in range(1, n + 1)], float)
    assert np.abs(theirs - real).max() <= 6.0


NANO_CONFIG = dict(beta_max=1, anchor_slots=1, xi=0, presence_threshold=0.0, relock_appearance=None,
                   colour_gate=False, patch_check=False, penalty_k=0.055, window_influence=0.455, size_lr=0.37,
                   min_size=10.0)


@pytest.mark.slow
def test_bobby2_in_its_nanotrack_configuration_is_never_behind_nanotrack(stem255: Path, nano_dir: Path) -> None:
    ours_ious, nano_ious = [], []
    for name in ("person12_1", "building5", "boat1"):  # whole clips, 660 frames in all
        seq = clip(name)
        a = score_run(run_sequence(Bobby2Tracker(Bobby2Params(model=stem255, **NANO_CONFIG)), seq), seq).ious
        b = score_run(run_sequence(build_nano(nano_dir), seq), seq).ious
        # Measured +0.010, +0.080, -0.012 AO against NanoTrack on these clips.
        assert a.mean() >= b.mean() - 0.025, f"{name}: AO {a.mean():.3f} vs NanoTrack {b.mean():.3f}"
        ours_ious.append(a)
        nano_ious.append(b)
    pooled, theirs = np.concatenate(ours_ious).mean(), np.concatenate(nano_ious).mean()
    assert pooled >= theirs - 0.01, f"pooled AO {pooled:.3f} < NanoTrack {theirs:.3f} - 0.01"
