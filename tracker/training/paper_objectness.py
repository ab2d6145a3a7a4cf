"""bobby2-paper's objectness head: collect its features from real tracking runs, then train it.

Why from tracking runs and not from sampled crops: the verdict has to tell "the box is on the target"
from "the target is gone" and from "the box has slid onto something else", and only the tracker's
own runs show what its responses look like in those three cases (with the buffer refreshing, the
window where SiamFC put it). Each clip is run once as a cut-away copy: after 40 % of it, a block of
frames from another clip of the same split is spliced in (absent, as if the drone turned away), then
the clip goes on where it was cut, as tracker/testset.py does for the test set.

Labels: 1 where the target is present and the box overlaps it (IoU >= 0.3); 0 where it is absent or
the box has left it (IoU < 0.05); frames in between are not used. Training clips: every non-test,
non-validation clip of ../shared/data/{sot,sot_extra,sot_more} (tracker/training/split.py); the
validation clips choose the training step; test clips are never read.

    python -m tracker.training.paper_objectness collect --backbone siamfc-fd30 --split train --out runs/paper_obj/fd30-train.npz
    python -m tracker.training.paper_objectness collect --backbone siamfc-fd30 --split validation --out runs/paper_obj/fd30-val.npz
    python -m tracker.training.paper_objectness train --train runs/paper_obj/fd30-train.npz \\
        --val runs/paper_obj/fd30-val.npz --out tracker/models/bobby2_paper.fd30.objectness.npz
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tracker.datasets import Sequence, open_dataset
from tracker.metrics import iou
from tracker.training import TrainingError
from tracker.training.split import is_test, is_validation

log = logging.getLogger(__name__)
PROJECT_ROOT = Path(__file__).resolve().parents[2]
DATA_ROOTS = tuple(PROJECT_ROOT.parent / "shared" / "data" / d for d in ("sot", "sot_extra", "sot_more"))
POSITIVE_IOU = 0.3
NEGATIVE_IOU = 0.05


@dataclass(frozen=True)
class CutPlan:
    """Where the absent block goes: after `at` of the clip, min(`frames`, `share` of the clip) frames."""

    at: float = 0.4
    frames: int = 30
    share: float = 0.25


def split_clips(split: str, roots: tuple[Path, ...] = DATA_ROOTS) -> list[Sequence]:
    """The clips of `split` ("train" or "validation"); never a test clip."""
    if split not in ("train", "validation"):
        raise TrainingError(f"--split {split}: only train or validation (test clips are never read here)")
    out: list[Sequence] = []
    for root in roots:
        if not root.is_dir():
            raise TrainingError(f"data folder {root} not found (../shared/data beside the project)")
        for seq in open_dataset(root):
            if is_test(seq.name):
                continue
            if is_validation(seq.name) == (split == "validation"):
                out.append(seq)
    if not out:
        raise TrainingError(f"no {split} clips under {', '.join(map(str, roots))}")
    return sorted(out, key=lambda s: s.name)


def cut_frames(seq: Sequence, donor: Sequence, plan: CutPlan) -> tuple[list[tuple[Sequence, int]], np.ndarray, np.ndarray]:
    """(frame sources, gt boxes, absent mask) of `seq` with a block of `donor` spliced in."""
    n = len(seq)
    cut = int(n * plan.at)
    block = max(1, min(plan.frames, int(n * plan.share)))
    mid = max(0, len(donor) // 2 - block // 2)
    src = [(seq, i) for i in range(cut)] + [(donor, (mid + j) % len(donor)) for j in range(block)]
    src += [(seq, i) for i in range(cut, n)]
    nan = np.full((block, 4), np.nan)
    boxes = np.concatenate([seq.boxes[:cut], nan, seq.boxes[cut:]])
    absent = np.concatenate([seq.absent[:cut], np.ones(block, bool), seq.absent[cut:]])
    return src, boxes, absent


def collect(backbone: str, split: str, out: Path, plan: CutPlan = CutPlan(), max_frames: int | None = None) -> dict[str, Any]:
    """Run bobby2-paper (β 4, ξ 10, verdict off, recording features) over the split's cut clips
    (each cut to its first `max_frames` frames first, when given: the AlexNet costs 4x fd30's time)."""
    from tracker.paper import build_paper
    from tracker.paper.objectness import FEATURES
    from tracker.paper.params import PaperParams

    clips = split_clips(split)
    params = PaperParams(backbone=backbone, beta=4, xi=10, presence_threshold=0.0, refresh_threshold=0.0)
    feats: list[np.ndarray] = []
    labels: list[float] = []
    ious: list[float] = []
    clip_ids: list[int] = []
    t0 = time.perf_counter()
    if max_frames is not None:
        clips = [s.head(max_frames) for s in clips]
    for k, seq in enumerate(clips):
        donor = clips[(k + 1) % len(clips)]
        src, boxes, absent = cut_frames(seq, donor, plan)
        first = int(np.flatnonzero(~absent)[0])
        tracker = build_paper("bobby2-paper", params=params, record=True)
        frame = src[first][0].read_frame(src[first][1])
        size = frame.shape[1::-1]
        tracker.init(frame, tuple(float(v) for v in boxes[first]))  # type: ignore[arg-type]
        for i in range(first + 1, len(src)):
            s, j = src[i]
            frame = s.read_frame(j)
            if frame.shape[1::-1] != size:
                frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
            result = tracker.update(frame)
            assert tracker.last_features is not None
            o = 0.0 if absent[i] else float(iou(np.asarray([result.box]), boxes[i : i + 1])[0])
            label = 0.0 if absent[i] or o < NEGATIVE_IOU else (1.0 if o >= POSITIVE_IOU else np.nan)
            feats.append(tracker.last_features.copy())
            labels.append(label)
            ious.append(o)
            clip_ids.append(k)
        log.info("%s: %d frames (%.0f s so far)", seq.name, len(src) - first - 1, time.perf_counter() - t0)
    meta = {
        "backbone": backbone,
        "split": split,
        "clips": [c.name for c in clips],
        "features": list(FEATURES),
        "plan": plan.__dict__,
        "params": {"beta": 4, "xi": 10, "verdict": "off (refresh ungated)"},
        "max_frames": max_frames,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out, x=np.asarray(feats), y=np.asarray(labels), iou=np.asarray(ious), clip=np.asarray(clip_ids), meta=np.array(json.dumps(meta))
    )
    y = np.asarray(labels)
    return {**meta, "frames": len(y), "positives": int(np.sum(y == 1)), "negatives": int(np.sum(y == 0))}


def _load(path: Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    if not path.is_file():
        raise TrainingError(f"features file {path} not found (run `collect` first)")
    with np.load(path, allow_pickle=False) as d:
        x, y, meta = d["x"].astype(np.float64), d["y"].astype(np.float64), json.loads(str(d["meta"]))
    keep = np.isfinite(y) & np.all(np.isfinite(x), axis=1)
    return x[keep], y[keep], meta


def train(train_path: Path, val_path: Path, out: Path, *, hidden: int = 16, steps: int = 3000, lr: float = 1e-2,
          weight_decay: float = 1e-3, seed: int = 0) -> dict[str, Any]:
    """Full-batch Adam on class-balanced logistic loss; the step with the lowest validation loss is kept."""
    import torch

    torch.manual_seed(seed)
    x, y, meta = _load(train_path)
    xv, yv, meta_v = _load(val_path)
    if meta["backbone"] != meta_v["backbone"]:
        raise TrainingError(f"train features are {meta['backbone']}, validation {meta_v['backbone']}")
    if meta["split"] != "train" or meta_v["split"] != "validation":
        raise TrainingError(f"--train must be a train split and --val a validation split (got {meta['split']}, {meta_v['split']})")
    mu, sigma = x.mean(axis=0), x.std(axis=0) + 1e-6
    t = torch.as_tensor((x - mu) / sigma, dtype=torch.float32)
    tv = torch.as_tensor((xv - mu) / sigma, dtype=torch.float32)
    yt, yvt = torch.as_tensor(y, dtype=torch.float32), torch.as_tensor(yv, dtype=torch.float32)

    def balanced(labels: torch.Tensor) -> torch.Tensor:
        pos = labels.mean().clamp(1e-3, 1 - 1e-3)
        return torch.where(labels > 0.5, 0.5 / pos, 0.5 / (1 - pos))

    w, wv = balanced(yt), balanced(yvt)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    loss_fn = torch.nn.functional.binary_cross_entropy_with_logits
    best: tuple[float, int, dict[str, torch.Tensor]] = (float("inf"), -1, {})
    for step in range(steps):
        opt.zero_grad()
        loss = loss_fn(net(t)[:, 0], yt, weight=w)
        loss.backward()
        opt.step()
        if step % 25 == 0 or step == steps - 1:
            with torch.no_grad():
                vl = float(loss_fn(net(tv)[:, 0], yvt, weight=wv))
            if vl < best[0]:
                best = (vl, step, {k: v.detach().clone() for k, v in net.state_dict().items()})
    net.load_state_dict(best[2])
    with torch.no_grad():
        pv = torch.sigmoid(net(tv)[:, 0]).numpy()
        pt = torch.sigmoid(net(t)[:, 0]).numpy()
    acc = {
        "train_balanced_acc": _balanced_acc(pt, y),
        "val_balanced_acc": _balanced_acc(pv, yv),
        "val_loss": round(best[0], 4),
        "step": best[1],
    }
    state = net.state_dict()
    record = {
        "features": meta["features"],
        "backbone": meta["backbone"],
        "train": {"file": str(train_path), "clips": meta["clips"], "frames": len(y), "positives": int(y.sum())},
        "validation": {"file": str(val_path), "clips": meta_v["clips"], "frames": len(yv), "positives": int(yv.sum())},
        "fit": {"hidden": hidden, "steps": steps, "lr": lr, "weight_decay": weight_decay, "seed": seed, **acc},
        "labels": f"1: present and IoU >= {POSITIVE_IOU}; 0: absent or IoU < {NEGATIVE_IOU}",
        "created_by": "python -m tracker.training.paper_objectness train",
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        out,
        mu=mu.astype(np.float32), sigma=sigma.astype(np.float32),
        w1=state["0.weight"].numpy().T.astype(np.float32), b1=state["0.bias"].numpy().astype(np.float32),
        w2=state["2.weight"].numpy().T.astype(np.float32), b2=state["2.bias"].numpy().astype(np.float32),
        meta=np.array(json.dumps(record)),
    )
    return record


def _balanced_acc(p: np.ndarray, y: np.ndarray, threshold: float = 0.5) -> float:
    pos, neg = y > 0.5, y <= 0.5
    tpr = float(np.mean(p[pos] >= threshold)) if pos.any() else float("nan")
    tnr = float(np.mean(p[neg] < threshold)) if neg.any() else float("nan")
    return round((tpr + tnr) / 2.0, 4)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tracker.training.paper_objectness", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="run the tracker over a split's cut-away clips, saving features and labels")
    c.add_argument("--backbone", choices=("siamfc", "siamfc-fd30"), required=True)
    c.add_argument("--split", choices=("train", "validation"), required=True)
    c.add_argument("--out", type=Path, required=True, help="features .npz (research data: runs/, never committed)")
    c.add_argument("--max-frames", type=int, help="use only the first N frames of each clip (before the cut)")
    t = sub.add_parser("train", help="fit the head on train features, choosing the step on validation")
    t.add_argument("--train", type=Path, required=True)
    t.add_argument("--val", type=Path, required=True)
    t.add_argument("--out", type=Path, required=True, help="e.g. tracker/models/bobby2_paper.fd30.objectness.npz")
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--hidden", type=int, default=16)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if args.cmd == "collect":
            info = collect(args.backbone, args.split, args.out, max_frames=args.max_frames)
        else:
            import torch

            torch.set_num_threads(1)
            info = train(args.train, args.val, args.out, steps=args.steps, hidden=args.hidden)
    except TrainingError as exc:
        print(f"paper_objectness: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(info, indent=1)[:2000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
