"""BOBBY2 losses.

`pi` (map head): label assignment on the score grid (positive inside a small ellipse around the target
centre, negative outside the box-sized ellipse, ignored between; all negative when the target is
absent), balanced cross-entropy on the 2-way cls logits, IoU loss on l/t/r/b at positive locations,
and α × BCE on scene objectness: loss = cls + y_obj * iou + α * obj.
`paper` (box head): y_obj * SmoothL1(box) + α * CE(objectness).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F


@dataclass(frozen=True)
class LossConfig:
    alpha: float = 10.0  # objectness weight (the paper's 10)
    loc_weight: float = 1.0
    pos_radius: float = 0.25  # positive ellipse semi-axes as a fraction of box w, h
    neg_radius: float = 0.5
    # paper: the box term. smoothl1 on crop fractions (scale 1) made the box loss ~1e-3 against
    # alpha * CE ~ 1-6, so the FC learned objectness and an average box; l1 on coordinates scaled to
    # 0..10 is GOTURN's choice for the same FC regression (see the paper config in train.py).
    paper_box: str = "smoothl1"
    paper_box_scale: float = 1.0


@dataclass(frozen=True)
class LossTerms:
    total: torch.Tensor
    cls: torch.Tensor
    loc: torch.Tensor
    obj: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {k: float(getattr(self, k).detach()) for k in ("total", "cls", "loc", "obj")}


def grid_points(size: int, stride: int, offset: float, device: torch.device | None = None) -> torch.Tensor:
    """Crop-pixel coordinates of the score-map locations: [2, size, size] (x, y)."""
    r = offset + stride * torch.arange(size, dtype=torch.float32, device=device)
    yy, xx = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([xx, yy])


def assign_labels(
    boxes: torch.Tensor, present: torch.Tensor, points: torch.Tensor, cfg: LossConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """boxes [N,4] x1y1x2y2 -> (labels [N,H,W] 1 pos / 0 neg / -1 ignore, loc targets [N,4,H,W])."""
    x1, y1, x2, y2 = (boxes[:, k, None, None] for k in range(4))
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    w, h = (x2 - x1).clamp(min=1.0), (y2 - y1).clamp(min=1.0)
    px, py = points[0][None], points[1][None]
    dist_pos = ((px - cx) / (w * cfg.pos_radius)) ** 2 + ((py - cy) / (h * cfg.pos_radius)) ** 2
    dist_neg = ((px - cx) / (w * cfg.neg_radius)) ** 2 + ((py - cy) / (h * cfg.neg_radius)) ** 2
    labels = torch.full_like(dist_pos, -1.0)
    labels[dist_neg > 1.0] = 0.0
    labels[dist_pos <= 1.0] = 1.0
    # a small target may fall between grid points: its nearest location is always positive
    n = boxes.shape[0]
    flat = dist_pos.reshape(n, -1)
    nearest = flat.argmin(dim=1)
    labels.reshape(n, -1)[torch.arange(n), nearest] = 1.0
    labels[present < 0.5] = 0.0
    targets = torch.stack([px - x1, py - y1, x2 - px, y2 - py], dim=1)
    return labels, targets


def iou_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """1 - IoU for l, t, r, b distances from the same point ([K,4] each)."""
    pl, pt, pr, pb = pred.unbind(1)
    tl, tt, tr, tb = target.unbind(1)
    pa = (pl + pr) * (pt + pb)
    ta = (tl + tr) * (tt + tb)
    iw = torch.minimum(pl, tl) + torch.minimum(pr, tr)
    ih = torch.minimum(pt, tt) + torch.minimum(pb, tb)
    inter = iw.clamp(min=0) * ih.clamp(min=0)
    return 1.0 - inter / (pa + ta - inter).clamp(min=1e-6)


def pi_loss(
    cls_logits: torch.Tensor,
    loc: torch.Tensor,
    obj_logit: torch.Tensor,
    boxes: torch.Tensor,
    present: torch.Tensor,
    points: torch.Tensor,
    cfg: LossConfig,
) -> LossTerms:
    labels, targets = assign_labels(boxes, present, points, cfg)
    log_p = F.log_softmax(cls_logits, dim=1)
    pos, neg = labels == 1.0, labels == 0.0
    zero = cls_logits.sum() * 0.0
    cls_pos = -log_p[:, 1][pos].mean() if pos.any() else zero
    cls_neg = -log_p[:, 0][neg].mean() if neg.any() else zero
    cls = 0.5 * (cls_pos + cls_neg)
    if pos.any():
        p = loc.permute(0, 2, 3, 1)[pos]
        t = targets.permute(0, 2, 3, 1)[pos]
        loc_loss = iou_loss(p, t).mean()
    else:
        loc_loss = zero
    obj = F.binary_cross_entropy_with_logits(obj_logit, present)
    total = cls + cfg.loc_weight * loc_loss + cfg.alpha * obj
    return LossTerms(total, cls, loc_loss, obj)


def paper_loss(
    box: torch.Tensor,
    obj_logits: torch.Tensor,
    boxes: torch.Tensor,
    present: torch.Tensor,
    cfg: LossConfig,
    crop_size: float = 224.0,
) -> LossTerms:
    """Box loss on present samples only (y_obj), on the box as a fraction of the crop side times
    `cfg.paper_box_scale` (smoothl1 or l1), plus alpha x CE on objectness."""
    k = cfg.paper_box_scale / crop_size
    if cfg.paper_box == "l1":
        reg = F.l1_loss(box * k, boxes * k, reduction="none").mean(dim=1)
    else:
        reg = F.smooth_l1_loss(box * k, boxes * k, reduction="none").mean(dim=1)
    reg = (reg * present).sum() / present.sum().clamp(min=1.0)
    obj = F.cross_entropy(obj_logits, present.long())
    total = reg + cfg.alpha * obj
    return LossTerms(total, reg * 0.0, reg, obj)
