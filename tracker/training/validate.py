"""A small pure-torch/numpy tracking loop for validation AO during training (not the flight runtime).

It follows the runtime's rules closely enough to choose checkpoints: NanoTrack-style search (cosine
window, scale/ratio penalty, box smoothing), square padded crops from tracker.crop, and BOBBY2's
buffer: slot 0 pinned to the first exemplar, the other slots refreshed FIFO every ξ frames from
confident frames only. Scored with tracker.metrics (GOT-10k style, pooled over the videos).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from tracker.crop import context_side, crop_square
from tracker.metrics import Summary, score_frames, summarize
from tracker.training.data import SequenceLike
from tracker.training.losses import grid_points
from tracker.training.models import Bobby2Paper, Bobby2Pi

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopParams:
    window_influence: float = 0.46
    penalty_k: float = 0.15
    lr: float = 0.35
    xi: int = 10
    refresh: bool = True
    refresh_obj: float = 0.8
    refresh_score: float = 0.8
    present_threshold: float = 0.5


Features = Callable[[np.ndarray], np.ndarray]  # NCHW raw BGR float32 -> backbone features


def _change(r: np.ndarray) -> np.ndarray:
    return np.maximum(r, 1.0 / r)


def _sz(w: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
    pad = (np.asarray(w) + np.asarray(h)) * 0.5
    return np.sqrt((np.asarray(w) + pad) * (np.asarray(h) + pad))


def _nchw(crop: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(crop.transpose(2, 0, 1)[None], np.float32)


def track_sequence(
    model: Bobby2Pi, features: Features, seq: SequenceLike, params: LoopParams
) -> tuple[np.ndarray, np.ndarray]:
    """Run one sequence from its first present frame; (pred boxes [N,4], said-present [N])."""
    cfg = model.config
    X, Z, beta = cfg.search_size, cfg.exemplar_size, cfg.beta
    size = model.score_size
    points = grid_points(size, model.stride, model.score_offset).numpy()
    hann = np.hanning(size)
    window = np.outer(hann, hann)
    n = len(seq.absent)
    present_idx = np.flatnonzero(~np.asarray(seq.absent))
    start = int(present_idx[0])
    boxes = np.full((n, 4), np.nan)
    said = np.zeros(n, bool)
    frame = seq.read_frame(start)
    x, y, w, h = (float(v) for v in seq.boxes[start])
    cx, cy = x + w / 2, y + h / 2
    boxes[start] = (x, y, w, h)
    said[start] = True

    def exemplar_feat(img: np.ndarray, cx: float, cy: float, w: float, h: float) -> torch.Tensor:
        z, _ = crop_square(img, (cx, cy), context_side(w, h, cfg.context_amount), Z)
        return torch.from_numpy(features(_nchw(z)))

    zf0 = exemplar_feat(frame, cx, cy, w, h)
    zbuf = torch.zeros(1, beta, *zf0.shape[1:])
    zbuf[0, 0] = zf0[0]
    zmask = torch.zeros(1, beta)
    zmask[0, 0] = 1.0
    next_slot = 1
    for i in range(start + 1, n):
        frame = seq.read_frame(i)
        fh, fw = frame.shape[:2]
        s_x = context_side(w, h, cfg.context_amount) * X / Z
        scale = X / s_x
        xcrop, _ = crop_square(frame, (cx, cy), s_x, X)
        xf = torch.from_numpy(features(_nchw(xcrop)))
        with torch.no_grad():
            out = model.track_features(xf, zbuf, zmask)
        score = torch.softmax(out.cls_logits, dim=1)[0, 1].numpy()
        loc = out.loc[0].numpy()
        obj = float(torch.sigmoid(out.obj_logit)[0])
        pw, ph = loc[0] + loc[2], loc[1] + loc[3]
        pcx, pcy = points[0] + (loc[2] - loc[0]) / 2, points[1] + (loc[3] - loc[1]) / 2
        s_c = _change(_sz(pw, ph) / _sz(w * scale, h * scale))
        r_c = _change((w / h) / np.maximum(pw / np.maximum(ph, 1e-6), 1e-6))
        penalty = np.exp(-(r_c * s_c - 1) * params.penalty_k)
        pscore = penalty * score * (1 - params.window_influence) + window * params.window_influence
        k = np.unravel_index(int(np.argmax(pscore)), pscore.shape)
        lr = float(penalty[k] * score[k] * params.lr)
        cx = cx + (float(pcx[k]) - X / 2) / scale
        cy = cy + (float(pcy[k]) - X / 2) / scale
        w = w * (1 - lr) + float(pw[k]) / scale * lr
        h = h * (1 - lr) + float(ph[k]) / scale * lr
        cx, cy = float(np.clip(cx, 0, fw)), float(np.clip(cy, 0, fh))
        w, h = float(np.clip(w, 4, fw)), float(np.clip(h, 4, fh))
        boxes[i] = (cx - w / 2, cy - h / 2, w, h)
        said[i] = obj >= params.present_threshold
        if (
            params.refresh
            and beta > 1
            and (i - start) % params.xi == 0
            and obj >= params.refresh_obj
            and float(score[k]) >= params.refresh_score
        ):
            zbuf[0, next_slot] = exemplar_feat(frame, cx, cy, w, h)[0]
            zmask[0, next_slot] = 1.0
            next_slot = 1 + next_slot % (beta - 1)
    return boxes, said


def track_paper_sequence(
    model: Bobby2Paper, features: Features, seq: SequenceLike, params: LoopParams
) -> tuple[np.ndarray, np.ndarray]:
    """The paper config's loop (as tracker/bobby2/runtime.py with its box head): crop at the belief,
    the FC box becomes the belief when objectness says present, else the belief stays; slot 0 pinned,
    the others refreshed FIFO every ξ frames from confident frames. (pred boxes [N,4], said-present [N])."""
    cfg = model.config
    X, Z, beta = cfg.search_size, cfg.exemplar_size, cfg.beta
    n = len(seq.absent)
    start = int(np.flatnonzero(~np.asarray(seq.absent))[0])
    boxes = np.full((n, 4), np.nan)
    said = np.zeros(n, bool)
    frame = seq.read_frame(start)
    x, y, w, h = (float(v) for v in seq.boxes[start])
    cx, cy = x + w / 2, y + h / 2
    boxes[start] = (x, y, w, h)
    said[start] = True

    def exemplar_feat(img: np.ndarray, cx: float, cy: float, w: float, h: float) -> torch.Tensor:
        z, _ = crop_square(img, (cx, cy), context_side(w, h, cfg.context_amount), Z)
        return torch.from_numpy(features(_nchw(z)))

    zf0 = exemplar_feat(frame, cx, cy, w, h)
    zbuf = torch.zeros(1, beta, *zf0.shape[1:])
    zbuf[0, 0] = zf0[0]
    zmask = torch.zeros(1, beta)
    zmask[0, 0] = 1.0
    next_slot = 1
    for i in range(start + 1, n):
        frame = seq.read_frame(i)
        fh, fw = frame.shape[:2]
        s_x = context_side(w, h, cfg.context_amount) * X / Z
        scale = X / s_x
        xcrop, _ = crop_square(frame, (cx, cy), s_x, X)
        with torch.no_grad():
            out = model.track_features(torch.from_numpy(features(_nchw(xcrop))), zbuf, zmask)
        x1, y1, x2, y2 = (float(v) for v in out.box[0])
        obj = float(torch.softmax(out.obj_logits, dim=1)[0, 1])
        said[i] = obj >= params.present_threshold
        if said[i]:
            cx = float(np.clip(cx + ((x1 + x2) / 2 - X / 2) / scale, 0, fw))
            cy = float(np.clip(cy + ((y1 + y2) / 2 - X / 2) / scale, 0, fh))
            w = float(np.clip(abs(x2 - x1) / scale, 4, fw))
            h = float(np.clip(abs(y2 - y1) / scale, 4, fh))
        boxes[i] = (cx - w / 2, cy - h / 2, w, h)
        if params.refresh and beta > 1 and said[i] and (i - start) % params.xi == 0 and obj >= params.refresh_obj:
            zbuf[0, next_slot] = exemplar_feat(frame, cx, cy, w, h)[0]
            zmask[0, next_slot] = 1.0
            next_slot = 1 + next_slot % (beta - 1)
    return boxes, said


def validate(
    model: Bobby2Pi | Bobby2Paper,
    features: Features,
    sequences: Sequence[SequenceLike],
    params: LoopParams | None = None,
) -> Summary:
    """Pooled GOT-10k-style summary of the loop over `sequences`."""
    params = params or LoopParams()
    was_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        parts = []
        for seq in sequences:
            if isinstance(model, Bobby2Paper):
                boxes, said = track_paper_sequence(model, features, seq, params)
            else:
                boxes, said = track_sequence(model, features, seq, params)
            start = int(np.flatnonzero(~np.asarray(seq.absent))[0])
            # frames before the first present one never count (they are absent anyway)
            pred = np.where(np.isfinite(boxes), boxes, 0.0)
            parts.append(score_frames(pred, said, np.nan_to_num(seq.boxes), seq.absent, init_index=start))
        return summarize(parts)
    finally:
        cv2.setNumThreads(was_threads)
