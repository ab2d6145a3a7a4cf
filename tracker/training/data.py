"""Training samples for BOBBY2 `pi`: crops from real and synthetic sequences, turned into cached
backbone features ("rounds") so the head trains fast on a CPU.

A round is planned from one seed: every sample names its scene crop (positive: around the target with
random shift and scale; negative, ~30 %: background beside/away from the target, another clip's frame,
or the last known place of an absent target) and its β exemplar slots (frames t-d, t-d-ξ, ... with slot
0 often the pinned first exemplar; 0-75 % of the other slots replaced by background patches or other
objects; some left empty). Colour jitter is drawn per sequence per round, so a scene and its exemplars
always share it. Each frame is read once per round and all its crops go through the frozen backbone in
batches; exemplar features are stored once in a bank and samples refer to them by index.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import defaultdict
from collections.abc import Callable
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch
from tqdm import tqdm

from tracker.crop import box_to_crop, context_side, crop_square
from tracker.training import TrainingError
from tracker.training.split import is_test, is_validation
from tracker.training.synth import SynthConfig, SyntheticSequence

log = logging.getLogger(__name__)


class SequenceLike(Protocol):
    """What training needs from a clip (tracker.datasets.Sequence and SyntheticSequence both fit)."""

    @property
    def name(self) -> str: ...

    @property
    def boxes(self) -> np.ndarray: ...

    @property
    def absent(self) -> np.ndarray: ...

    def read_frame(self, i: int) -> np.ndarray: ...


@dataclass(frozen=True)
class SampleConfig:
    exemplar_size: int = 127
    search_size: int = 255
    context_amount: float = 0.5
    beta: int = 4
    xi: int = 10  # frames between buffered exemplars
    negative_fraction: float = 0.3
    shift_sigma: float = 0.12  # scene-crop shift, fraction of the search side (clipped at 2.5 sigma)
    scale_jitter: float = 0.3  # log-uniform scene-crop scale jitter
    exemplar_shift: float = 0.03
    exemplar_scale: float = 0.05
    pinned_first_prob: float = 0.5
    distractor_counts: tuple[float, ...] = (0.4, 0.25, 0.2, 0.15)  # P(0, 1, 2, 3 slots replaced)
    empty_prob: float = 0.3
    synthetic_fraction: float = 0.5
    colour_gain: float = 0.2
    colour_bias: float = 20.0
    gray_prob: float = 0.05
    background_pool: int = 512  # background patches per round, shared by the distractor slots
    exemplar_snap: int = 3  # exemplar frames rounded down to multiples of this (fewer crops per round)
    # Look-alikes (DaSiamRPN's semantic negatives, made by pasting): this share of the scene crops
    # (pi config) gets another clip's target pasted in, at the target's size in the crop (x 0.8-1.25),
    # 0.6-1.6 target sizes from the target in a positive crop, anywhere in a negative one. Labels are
    # unchanged: only the exemplar's own target is positive, so the class tower must learn identity.
    paste_prob: float = 0.0
    # Scene windows (paper config, SiamFC's AlexNet: no padding, stride 8, so a feature window of a larger
    # crop is exactly the features of a smaller crop inside it). scene_windows > 1: each positive frame is
    # cut once as a (search_size + 2 * window_margin * window_stride)-px crop and yields that many positive
    # samples, each a window at a different shift (the shift drawn from shift_sigma, in whole feature cells
    # plus a sub-cell jitter of the big crop's centre), all sharing one set of exemplar slots; the frame
    # also gives round(scene_windows * negative_fraction / (1 - negative_fraction)) negatives on the same
    # slots. 1 = one crop per sample (the pi config: NanoTrack's padded convs make windows inexact).
    scene_windows: int = 1
    window_margin: int = 5  # feature cells each side of the centred window (5 x 8 px = 39 % of 127)
    window_stride: int = 8  # the backbone's total stride in crop pixels


# -----------------------------------------------------------------------------------------------------
# Loading


def load_sequences(
    data: Path, extra: Path | SequenceABC[Path] | None
) -> tuple[list[SequenceLike], list[SequenceLike]]:
    """(training, validation) sequences from a GOT-10k-layout root (+ optional extra roots).

    Validation videos (split.VALIDATION_VIDEOS) are only ever returned in the second list; test
    videos (split.TEST_VIDEOS) are never returned.
    """
    from tracker.datasets import DatasetError, open_dataset

    extras = [] if extra is None else [extra] if isinstance(extra, Path) else list(extra)
    roots = [data, *extras]
    train: list[SequenceLike] = []
    val: list[SequenceLike] = []
    for root in roots:
        if not root.exists():
            raise TrainingError(f"dataset folder not found: {root}")
        try:
            seqs = open_dataset(root)
        except DatasetError as exc:
            raise TrainingError(f"malformed dataset {root}: {exc}") from exc
        for s in seqs:
            # By the project's fixed split, or by a clip's own meta_info.ini (the rendered set says so);
            # a cut-away or pan-away copy (tracker/testset.py) by the clip it was made from.
            split = s.meta.get("split")
            clip = s.source_clip
            if not is_test(clip) and split != "test":
                (val if is_validation(clip) or split == "validation" else train).append(s)
    if not train:
        raise TrainingError(f"no training sequences in {', '.join(map(str, roots))}")
    return train, val


def make_synthetic(
    sources: SequenceABC[SequenceLike], count: int, seed: int, config: SynthConfig | None = None
) -> list[SequenceLike]:
    """`count` synthetic sequences: objects from `sources` on other sources' backgrounds."""
    rng = np.random.default_rng(seed)
    out: list[SequenceLike] = []

    def object_patch(seq: SequenceLike) -> np.ndarray | None:
        present = np.flatnonzero(~np.asarray(seq.absent))
        if present.size == 0:
            return None
        i = int(rng.choice(present))
        x, y, w, h = (float(v) for v in seq.boxes[i])
        if w < 6 or h < 6:
            return None
        frame = seq.read_frame(i)
        x0, y0 = max(int(round(x)), 0), max(int(round(y)), 0)
        patch = frame[y0 : int(round(y + h)), x0 : int(round(x + w))]
        return patch.copy() if min(patch.shape[:2]) >= 6 else None

    attempts = 0
    while len(out) < count and attempts < count * 5:
        attempts += 1
        a, b, c = (int(v) for v in rng.choice(len(sources), 3, replace=len(sources) < 3))
        target = object_patch(sources[a])
        other = object_patch(sources[c])
        if target is None:
            continue
        bg_seq = sources[b]
        background = bg_seq.read_frame(int(rng.integers(0, len(bg_seq.absent))))
        name = f"synth{len(out):04d}_{sources[a].name}_on_{bg_seq.name}"
        out.append(SyntheticSequence(name, background, target, [other] if other is not None else [], int(rng.integers(1 << 31)), config))
    return out


# -----------------------------------------------------------------------------------------------------
# One round of cached features


@dataclass
class FeatureRound:
    """Cached features of one round. zbuf slots index `bank`; -1 = empty slot."""

    xf: torch.Tensor  # [n, C, H, W] float16
    slots: torch.Tensor  # [n, β] int64
    bank: torch.Tensor  # [m, C, h, w] float16
    box: torch.Tensor  # [n, 4] x1, y1, x2, y2 in search-crop pixels (0 for negatives)
    present: torch.Tensor  # [n] float32

    def __len__(self) -> int:
        return int(self.xf.shape[0])

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        slots = self.slots[idx]
        mask = (slots >= 0).float()
        zbuf = self.bank[slots.clamp(min=0)].float() * mask[:, :, None, None, None]
        return self.xf[idx].float(), zbuf, mask, self.box[idx], self.present[idx]


def concat_rounds(rounds: SequenceABC[FeatureRound]) -> FeatureRound:
    offsets = np.cumsum([0] + [len(r.bank) for r in rounds[:-1]])
    slots = [torch.where(r.slots >= 0, r.slots + int(o), r.slots) for r, o in zip(rounds, offsets, strict=True)]
    return FeatureRound(
        xf=torch.cat([r.xf for r in rounds]),
        slots=torch.cat(slots),
        bank=torch.cat([r.bank for r in rounds]),
        box=torch.cat([r.box for r in rounds]),
        present=torch.cat([r.present for r in rounds]),
    )


class FeatureExtractor:
    """The frozen backbone run through onnxruntime (about 4x faster than eager torch on this CPU).

    The torch module is exported once to `work_dir`; features match torch to ~1e-5. Raw BGR 0..255
    NCHW float32 in, features out.
    """

    def __init__(self, backbone: torch.nn.Module, work_dir: Path, threads: int = 1) -> None:
        import onnxruntime as ort

        from tracker.bobby2.runtime import session_options

        work_dir.mkdir(parents=True, exist_ok=True)
        path = work_dir / "backbone_features.onnx"
        dummy = torch.zeros(1, 3, 255, 255)
        backbone = backbone.eval()
        with torch.no_grad():
            torch.onnx.export(
                backbone,
                (dummy,),
                str(path),
                dynamo=False,
                opset_version=17,
                input_names=["x"],
                output_names=["f"],
                dynamic_axes={"x": {0: "n", 2: "h", 3: "w"}, "f": {0: "n", 2: "fh", 3: "fw"}},
            )
        self._session = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])

    def __call__(self, batch: np.ndarray) -> np.ndarray:
        out = self._session.run(None, {"x": batch})[0]
        return np.asarray(out)


@dataclass(frozen=True)
class _Crop:
    seq: int
    frame: int
    cx: float
    cy: float
    side: float
    size: int
    key: int  # output slot: scene index (search crops) or bank index (exemplar crops)
    scene: bool = False  # a search crop (the paper config cuts both kinds at the same size)
    windows: tuple[tuple[int, int, int], ...] = ()  # big scene crop: (sample, column, row) feature windows
    paste: tuple[int, int, float, float, float, float] | None = None  # look-alike: seq, frame, cx, cy, w, h (crop px)


class RoundBuilder:
    """Plans a round from a seed and computes its features with `backbone` (frozen, eval mode)."""

    def __init__(
        self,
        real: SequenceABC[SequenceLike],
        synthetic: SequenceABC[SequenceLike],
        backbone: FeatureExtractor,
        config: SampleConfig,
        batch_size: int = 64,
    ) -> None:
        if not real and not synthetic:
            raise TrainingError("no training sequences")
        self.sequences: list[SequenceLike] = [*real, *synthetic]
        self.n_real = len(real)
        self.backbone = backbone
        self.cfg = config
        self.batch_size = batch_size
        self._present = [np.flatnonzero(~np.asarray(s.absent)) for s in self.sequences]
        lengths = np.array([len(s.absent) for s in self.sequences], np.float64)
        weights = np.sqrt(lengths) * np.array([p.size > 1 for p in self._present], np.float64)
        real_w, syn_w = weights[: self.n_real], weights[self.n_real :]
        frac = config.synthetic_fraction if syn_w.sum() > 0 else 0.0
        if real_w.sum() == 0:
            frac = 1.0
        parts = []
        if real_w.sum() > 0:
            parts.append(real_w / real_w.sum() * (1.0 - frac))
        else:
            parts.append(real_w)
        parts.append(syn_w / syn_w.sum() * frac if syn_w.sum() > 0 else syn_w)
        self._seq_p = np.concatenate(parts)

    # -- planning ------------------------------------------------------------------------------------

    def _last_present(self, s: int, f: int) -> int:
        pres = self._present[s]
        k = int(np.searchsorted(pres, f, side="right")) - 1
        return int(pres[k]) if k >= 0 else -1

    def _target_side(self, s: int, f: int) -> float:
        x, y, w, h = self.sequences[s].boxes[f]
        return context_side(float(w), float(h), self.cfg.context_amount)

    def plan(self, n: int, seed: int) -> tuple[list[_Crop], list[_Crop], np.ndarray, np.ndarray, np.ndarray]:
        """(scene crops, bank crops, slots [n,β], boxes [n,4], present [n]) for one round."""
        cfg = self.cfg
        windowed = cfg.scene_windows > 1
        rng = np.random.default_rng(seed)
        X, Z = cfg.search_size, cfg.exemplar_size
        scenes: list[_Crop] = []
        bank: list[_Crop] = []
        bank_index: dict[tuple[int, int], int] = {}
        slots = np.full((n, cfg.beta), -1, np.int64)
        boxes = np.zeros((n, 4), np.float32)
        present = np.zeros(n, np.float32)

        def exemplar(s: int, f: int) -> int:
            key = (s, f)
            if key not in bank_index:
                x, y, w, h = (float(v) for v in self.sequences[s].boxes[f])
                side = context_side(w, h, cfg.context_amount) * math.exp(rng.normal(0, cfg.exemplar_scale))
                cx = x + w / 2 + rng.normal(0, cfg.exemplar_shift) * side
                cy = y + h / 2 + rng.normal(0, cfg.exemplar_shift) * side
                bank_index[key] = len(bank)
                bank.append(_Crop(s, f, cx, cy, side, Z, len(bank)))
            return bank_index[key]

        pool: list[int] = []

        def background(side: float) -> int:
            # A pool of background patches per round, reused, so distractor slots stay cheap.
            if len(pool) >= cfg.background_pool and rng.random() < 0.9:
                return pool[int(rng.integers(0, len(pool)))]
            s = int(rng.integers(0, len(self.sequences)))
            f = int(rng.integers(0, len(self.sequences[s].absent)))
            h, w = self._frame_hw(s)
            bank.append(_Crop(s, f, rng.uniform(0, w), rng.uniform(0, h), side * math.exp(rng.uniform(-0.3, 0.3)), Z, len(bank)))
            pool.append(len(bank) - 1)
            return len(bank) - 1

        def fill_slots(i: int, s: int, t: int, d: int, side_ref: float) -> None:
            # exemplar slots: t-d, t-d-ξ, ...; slot 0 often the pinned first exemplar
            pres = self._present[s]
            for k in range(cfg.beta):
                f = t - d - k * cfg.xi
                f = self._last_present(s, f - f % cfg.exemplar_snap if f >= 0 else f)
                if f >= 0:
                    slots[i, k] = exemplar(s, f)
            if slots[i, 0] < 0 or rng.random() < cfg.pinned_first_prob:
                slots[i, 0] = exemplar(s, int(pres[0]))
            others = list(range(1, cfg.beta))
            r = int(rng.choice(len(cfg.distractor_counts), p=np.asarray(cfg.distractor_counts) / sum(cfg.distractor_counts)))
            for k in rng.permutation(others)[: min(r, len(others))]:
                if rng.random() < 0.5:
                    slots[i, k] = background(side_ref)
                else:
                    s2 = int(rng.integers(0, len(self.sequences)))
                    if s2 != s and self._present[s2].size:
                        slots[i, k] = exemplar(s2, int(rng.choice(self._present[s2])))
                    else:
                        slots[i, k] = background(side_ref)
            if rng.random() < cfg.empty_prob and others:
                for k in rng.permutation(others)[: int(rng.integers(1, len(others) + 1))]:
                    slots[i, k] = -1

        i = 0
        while i < n:
            s = int(rng.choice(len(self.sequences), p=self._seq_p))
            t = int(rng.integers(1, len(self.sequences[s].absent)))
            ref = self._last_present(s, t - 1)
            if ref < 0:
                continue
            if windowed:
                i = self._plan_frame(rng, s, t, ref, i, n, scenes, slots, boxes, present, fill_slots)
                continue
            negative = bool(rng.random() < cfg.negative_fraction) or bool(self.sequences[s].absent[t])
            side_ref = self._target_side(s, ref)
            s_x = side_ref * X / Z
            if not negative:
                x, y, w, h = (float(v) for v in self.sequences[s].boxes[t])
                s_x = self._target_side(s, t) * X / Z * math.exp(rng.uniform(-cfg.scale_jitter, cfg.scale_jitter))
                dx, dy = np.clip(rng.normal(0, cfg.shift_sigma, 2), -2.5 * cfg.shift_sigma, 2.5 * cfg.shift_sigma) * s_x
                center = (x + w / 2 - dx, y + h / 2 - dy)
                bx, by, bw, bh = box_to_crop((x, y, w, h), center, X / s_x, X)
                boxes[i] = (bx, by, bx + bw, by + bh)
                present[i] = 1.0
                scenes.append(_Crop(s, t, center[0], center[1], s_x, X, i, scene=True))
            else:
                scenes.append(self._negative_crop(rng, s, t, ref, s_x, i))
            if cfg.paste_prob > 0 and rng.random() < cfg.paste_prob:
                scenes[-1] = self._with_look_alike(rng, scenes[-1], s, boxes[i] if present[i] else None)
            fill_slots(i, s, t, int(rng.integers(1, cfg.xi + 1)), side_ref)
            i += 1
        return scenes, bank, slots, boxes, present

    def _with_look_alike(self, rng: np.random.Generator, crop: _Crop, s: int, box: np.ndarray | None) -> _Crop:
        """`crop` with another clip's target to paste in (see SampleConfig.paste_prob); unchanged when
        no other clip has a present frame."""
        others = [k for k in range(len(self.sequences)) if k != s and self._present[k].size]
        if not others:
            return crop
        s2 = int(others[int(rng.integers(0, len(others)))])
        f2 = int(rng.choice(self._present[s2]))
        X = float(crop.size)
        if box is not None:  # beside the target, at its size
            x1, y1, x2, y2 = (float(v) for v in box)
            w, h = (x2 - x1) * math.exp(rng.uniform(-0.22, 0.22)), (y2 - y1) * math.exp(rng.uniform(-0.22, 0.22))
            angle, dist = rng.uniform(0, 2 * math.pi), rng.uniform(0.6, 1.6) * max(x2 - x1, y2 - y1)
            cx, cy = (x1 + x2) / 2 + dist * math.cos(angle), (y1 + y2) / 2 + dist * math.sin(angle)
        else:  # anywhere, at the size an exemplar's target has in a scene crop
            side = X * self.cfg.exemplar_size / self.cfg.search_size / 2.0
            bw, bh = (float(v) for v in self.sequences[s2].boxes[f2][2:])
            k = side / max(math.sqrt(bw * bh), 1.0)
            w, h = bw * k, bh * k
            cx, cy = rng.uniform(0.2 * X, 0.8 * X), rng.uniform(0.2 * X, 0.8 * X)
        cx, cy = min(max(cx, w / 2), X - w / 2), min(max(cy, h / 2), X - h / 2)
        return dataclasses.replace(crop, paste=(s2, f2, cx, cy, max(w, 2.0), max(h, 2.0)))

    def _plan_frame(
        self,
        rng: np.random.Generator,
        s: int,
        t: int,
        ref: int,
        i: int,
        n: int,
        scenes: list[_Crop],
        slots: np.ndarray,
        boxes: np.ndarray,
        present: np.ndarray,
        fill_slots: Callable[[int, int, int, int, float], None],
    ) -> int:
        """Plan the samples of one frame for `scene_windows` (see SampleConfig); returns the next sample index.

        One big scene crop gives up to `scene_windows` positives; the negatives (and every sample of a
        frame where the target is absent) are single crops. All share the frame's exemplar slots
        (one draw of d), so the frame's exemplar crops are cut once.
        """
        cfg = self.cfg
        X, Z, M, st = cfg.search_size, cfg.exemplar_size, cfg.window_margin, cfg.window_stride
        seq = self.sequences[s]
        side_ref = self._target_side(s, ref)
        s_x = side_ref * X / Z
        d = int(rng.integers(1, cfg.xi + 1))
        ratio = cfg.negative_fraction / max(1.0 - cfg.negative_fraction, 1e-6)
        k_neg = int(math.floor(cfg.scene_windows * ratio + rng.random()))
        k_pos = 0 if seq.absent[t] else cfg.scene_windows
        if k_pos == 0:
            k_neg = max(k_neg, 1)
        if k_pos:
            x, y, w, h = (float(v) for v in seq.boxes[t])
            s_x = self._target_side(s, t) * X / Z * math.exp(rng.uniform(-cfg.scale_jitter, cfg.scale_jitter))
            scale = X / s_x  # crop pixels per frame pixel, the same in the big crop and its windows
            big = X + 2 * M * st
            # sub-cell jitter of the big crop's centre, so shifts are not only whole cells
            jx, jy = rng.uniform(-st / 2, st / 2, 2) / scale
            center = (x + w / 2 + jx, y + h / 2 + jy)
            bx, by, bw, bh = box_to_crop((x, y, w, h), center, scale, big)
            windows: list[tuple[int, int, int]] = []
            limit = 2.5 * cfg.shift_sigma * X
            for _ in range(k_pos):
                if i >= n:
                    break
                dx, dy = np.clip(rng.normal(0, cfg.shift_sigma * X, 2), -limit, limit)
                col = int(np.clip(M + round(dx / st), 0, 2 * M))
                row = int(np.clip(M + round(dy / st), 0, 2 * M))
                ox, oy = col * st, row * st
                boxes[i] = (bx - ox, by - oy, bx + bw - ox, by + bh - oy)
                present[i] = 1.0
                fill_slots(i, s, t, d, side_ref)
                windows.append((i, col, row))
                i += 1
            scenes.append(_Crop(s, t, center[0], center[1], s_x * big / X, big, windows[0][0], scene=True, windows=tuple(windows)))
        for _ in range(k_neg):
            if i >= n:
                break
            scenes.append(self._negative_crop(rng, s, t, ref, side_ref * X / Z, i))
            fill_slots(i, s, t, d, side_ref)
            i += 1
        return i

    def _frame_hw(self, s: int) -> tuple[int, int]:
        seq = self.sequences[s]
        cfg = getattr(seq, "config", None)
        if isinstance(cfg, SynthConfig):
            return cfg.height, cfg.width
        cache = self.__dict__.setdefault("_hw", {})
        if s not in cache:
            cache[s] = seq.read_frame(0).shape[:2]
        hw: tuple[int, int] = cache[s]
        return hw

    def _negative_crop(self, rng: np.random.Generator, s: int, t: int, ref: int, s_x: float, key: int) -> _Crop:
        seq = self.sequences[s]
        if seq.absent[t]:  # the target is gone: look where it was last seen
            x, y, w, h = (float(v) for v in seq.boxes[ref])
            return _Crop(s, t, x + w / 2, y + h / 2, s_x, self.cfg.search_size, key, scene=True)
        if rng.random() < 0.6:
            h_img, w_img = self._frame_hw(s)
            x, y, w, h = (float(v) for v in seq.boxes[t])
            for _ in range(20):
                cx, cy = rng.uniform(0, w_img), rng.uniform(0, h_img)
                half = s_x / 2
                if x > cx + half or x + w < cx - half or y > cy + half or y + h < cy - half:
                    return _Crop(s, t, cx, cy, s_x, self.cfg.search_size, key, scene=True)
        s2 = int(rng.integers(0, len(self.sequences)))
        while s2 == s and len(self.sequences) > 1:
            s2 = int(rng.integers(0, len(self.sequences)))
        h_img, w_img = self._frame_hw(s2)
        f2 = int(rng.integers(0, len(self.sequences[s2].absent)))
        return _Crop(s2, f2, rng.uniform(0, w_img), rng.uniform(0, h_img), s_x, self.cfg.search_size, key, scene=True)

    # -- feature extraction -----------------------------------------------------------------------------

    def _colours(self, seed: int) -> list[tuple[np.ndarray, np.ndarray, bool]]:
        rng = np.random.default_rng(seed + 7919)
        cfg = self.cfg
        return [
            (
                rng.uniform(1 - cfg.colour_gain, 1 + cfg.colour_gain, 3).astype(np.float32),
                rng.uniform(-cfg.colour_bias, cfg.colour_bias, 3).astype(np.float32),
                bool(rng.random() < cfg.gray_prob),
            )
            for _ in self.sequences
        ]

    def build(self, n: int, seed: int, progress: bool = True) -> FeatureRound:
        scenes, bank, slots, boxes, present = self.plan(n, seed)
        colours = self._colours(seed)
        by_frame: dict[tuple[int, int], list[_Crop]] = defaultdict(list)
        for c in [*scenes, *bank]:
            by_frame[(c.seq, c.frame)].append(c)
        xf: torch.Tensor | None = None
        zf: torch.Tensor | None = None
        n_samples = len(boxes)
        M = self.cfg.window_margin
        # keyed by (scene?, crop size): a backbone batch holds crops of one size
        pending: dict[tuple[bool, int], list[tuple[_Crop, np.ndarray]]] = defaultdict(list)

        def flush(kind: tuple[bool, int]) -> None:
            nonlocal xf, zf
            scene = kind[0]
            items = pending.pop(kind, [])
            if not items:
                return
            batch = np.ascontiguousarray(np.stack([a for _, a in items]).transpose(0, 3, 1, 2), np.float32)
            feats = torch.from_numpy(self.backbone(batch)).to(torch.float16)
            if scene:
                windowed = bool(items[0][0].windows)
                if xf is None:
                    side = feats.shape[-1] - (2 * M if windowed else 0)
                    xf = torch.zeros((n_samples, feats.shape[1], side, side), dtype=torch.float16)
                if windowed:
                    side = xf.shape[-1]
                    for k, (c, _) in enumerate(items):
                        for sample, col, row in c.windows:
                            xf[sample] = feats[k, :, row : row + side, col : col + side]
                else:
                    xf[[c.key for c, _ in items]] = feats
            else:
                if zf is None:
                    zf = torch.zeros((len(bank), *feats.shape[1:]), dtype=torch.float16)
                zf[[c.key for c, _ in items]] = feats

        keys = sorted(by_frame)
        for s, f in tqdm(keys, desc=f"round {seed} crops", disable=not progress, leave=False, unit="frame"):
            frame = self._jitter(self.sequences[s].read_frame(f), colours[s])
            pad = tuple(float(v) for v in cv2.mean(frame)[:3])
            for c in by_frame[(s, f)]:
                crop, _ = crop_square(frame, (c.cx, c.cy), c.side, c.size, pad_color=pad)  # type: ignore[arg-type]
                if c.paste is not None:
                    self._paste(crop, c.paste, colours)
                kind = (c.scene, c.size)
                pending[kind].append((c, crop))
                if len(pending[kind]) >= (self.batch_size if c.size <= self.cfg.search_size else max(self.batch_size // 4, 1)):
                    flush(kind)
        for kind in list(pending):
            flush(kind)
        if xf is None or zf is None:
            raise TrainingError("round produced no crops")
        return FeatureRound(xf, torch.from_numpy(slots), zf, torch.from_numpy(boxes), torch.from_numpy(present))

    def _paste(self, crop: np.ndarray, paste: tuple[int, int, float, float, float, float],
               colours: list[tuple[np.ndarray, np.ndarray, bool]]) -> None:
        """Paste another clip's target (its ground-truth box, resized) into `crop` in place."""
        s2, f2, cx, cy, w, h = paste
        other = self._jitter(self.sequences[s2].read_frame(f2), colours[s2])
        bx, by, bw, bh = (float(v) for v in self.sequences[s2].boxes[f2])
        H, W = other.shape[:2]
        x1, y1 = max(int(round(bx)), 0), max(int(round(by)), 0)
        x2, y2 = min(int(round(bx + bw)), W), min(int(round(by + bh)), H)
        pw, ph = int(round(w)), int(round(h))
        X = crop.shape[0]
        px, py = int(round(cx - pw / 2)), int(round(cy - ph / 2))
        if x2 - x1 < 2 or y2 - y1 < 2 or pw < 2 or ph < 2:
            return
        patch = cv2.resize(other[y1:y2, x1:x2], (pw, ph), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        # An elliptical, feathered mask: the box's corners are the other clip's background, and a hard
        # rectangle would teach the tower to spot pastes instead of telling objects apart.
        yy, xx = np.mgrid[0:ph, 0:pw].astype(np.float32)
        r2 = ((xx + 0.5) / pw * 2 - 1) ** 2 + ((yy + 0.5) / ph * 2 - 1) ** 2
        alpha = np.clip(2.0 * (1.0 - r2), 0.0, 1.0)[..., None]
        ox1, oy1, ox2, oy2 = max(px, 0), max(py, 0), min(px + pw, X), min(py + ph, X)
        if ox2 > ox1 and oy2 > oy1:
            a = alpha[oy1 - py : oy2 - py, ox1 - px : ox2 - px]
            region = crop[oy1:oy2, ox1:ox2].astype(np.float32)
            mixed = a * patch[oy1 - py : oy2 - py, ox1 - px : ox2 - px] + (1.0 - a) * region
            crop[oy1:oy2, ox1:ox2] = np.clip(mixed + 0.5, 0, 255).astype(np.uint8)

    @staticmethod
    def _jitter(frame: np.ndarray, colour: tuple[np.ndarray, np.ndarray, bool]) -> np.ndarray:
        gain, bias, gray = colour
        if gray:
            frame = cv2.cvtColor(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
        levels = np.arange(256, dtype=np.float32)[:, None] * gain[None, :] + bias[None, :]
        lut = np.clip(levels, 0, 255).astype(np.uint8).reshape(256, 1, 3)
        return cv2.LUT(frame, lut)
