"""The BOBBY2 training loop: feature rounds, optimisation, validation, checkpoints, resume, DDP.

With the backbone frozen, each round (data.RoundBuilder) turns a fresh set of augmented crops into
cached features; the trainable part (pi: buffer fusion + objectness, optionally NanoTrack's head at a
small rate; paper: mixing conv + FC) then trains on the last few rounds. Every few minutes the
state goes to ``last.pt`` (atomic write); every validation that beats the best AO also to ``best.pt``.
``resume`` restarts from ``last.pt`` with the optimiser, round counter and RNG state.

Under torchrun (WORLD_SIZE > 1) the trainable module is wrapped in DistributedDataParallel (gloo on
CPU). Each rank builds its rounds from its own seed (seed, round, rank), so the ranks see disjoint
samples, the same sharding a DistributedSampler gives; rank 0 validates and writes checkpoints.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from tracker.training import TrainingError
from tracker.training.backbone import load_nanotrack_state, read_nanotrack_checkpoint
from tracker.training.data import (
    FeatureExtractor,
    FeatureRound,
    RoundBuilder,
    SampleConfig,
    SequenceLike,
    concat_rounds,
    load_sequences,
    make_synthetic,
)
from tracker.training.losses import LossConfig, grid_points, paper_loss, pi_loss
from tracker.training.models import (
    PAPER,
    PI,
    Bobby2Paper,
    Bobby2Pi,
    ModelConfig,
    build_model,
    load_alexnet_features,
    load_siamfc_features,
)

log = logging.getLogger(__name__)

DEFAULT_NANOTRACK = Path(__file__).resolve().parents[2].parent / "shared" / "peers" / "nanotrack" / "v2" / "pytorch" / "nanotrackv2.pth"
#: The paper config's backbone: SiamFC's tracking-pretrained AlexNet (research use: read, never committed).
DEFAULT_SIAMFC = Path(__file__).resolve().parents[2].parent / "shared" / "peers" / "siamfc" / "siamfc_alexnet_bertinetto2016_int8dq.pth"


@dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = PI
    minutes: float = 60.0
    batch_size: int = 16
    lr: float = 1e-3
    head_lr_scale: float = 0.0  # pi: NanoTrack's head learning rate as a fraction of lr (0 = frozen)
    head_parts: str = "all"  # pi: which of NanoTrack's head trains when head_lr_scale > 0: all, or cls (box tower frozen)
    # Training clips left out of this run (before the synthetic ones are made from the rest), so an
    # experiment can check on footage the model never saw what the fixed validation videos lack
    # (crossings of look-alikes); the fixed split of tracker/training/split.py is untouched.
    hold_out: tuple[str, ...] = ()
    weight_decay: float = 1e-4
    round_samples: int = 2048
    keep_rounds: int = 4
    epochs_per_round: int = 2
    synthetic_sequences: int = 150
    checkpoint_minutes: float = 3.0
    validate_minutes: float = 8.0
    val_max_frames: int = 120  # per validation video during training (0 = whole videos)
    # Also keep every validated checkpoint as step<N>.pt (about 1.6 MB each for pi): the loop's own
    # validator is a simplified tracker, so the runtime may rank checkpoints differently.
    keep_snapshots: bool = False
    seed: int = 0
    # constant: lr throughout; onecycle: Smith's one-cycle policy (the paper's) over the time budget,
    # lr/25 -> lr over the first 30 %, then cosine down to lr/1e4 (as torch's OneCycleLR, by time).
    lr_schedule: str = "constant"
    # One thread: on this shared 2-core machine two OpenMP threads ran 25x slower (measured).
    threads: int = 1
    samples: SampleConfig = field(default_factory=SampleConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    @classmethod
    def for_variant(cls, variant: str, **overrides: Any) -> TrainConfig:
        if variant == "pi":
            base = cls()
        elif variant == "paper":
            # Measured 17 Dec on one fixed round of cached features (3,072 training samples, 768
            # validation samples from the validation videos; box IoU of positives with objectness
            # ignored, the middle-half prior scoring 0.416): the old SmoothL1 on crop fractions never moved
            # the box (0.416 after 300 steps), L1 on 0..10 coordinates (GOTURN's) 0.466 after 1,500 steps,
            # the same without channel dropout on the concatenated features and FC dropout 0.1: 0.531;
            # one-cycle to 3e-3 0.475 (vs 0.531 constant 3e-4) on the same steps. Scene windows: 3.9x the
            # samples per CPU minute (2,820 vs 730).
            base = cls(
                model=dataclasses.replace(PAPER, mix_dropout=0.0, fc_dropout=0.1),
                lr=3e-4,
                weight_decay=1e-2,
                batch_size=32,  # the paper's
                samples=SampleConfig(exemplar_size=PAPER.exemplar_size, search_size=PAPER.search_size, scene_windows=8),
                loss=LossConfig(paper_box="l1", paper_box_scale=10.0),
                round_samples=4096,
                keep_rounds=6,
                epochs_per_round=1,
                synthetic_sequences=60,
            )
        else:
            raise TrainingError(f"unknown config {variant!r} (choose pi or paper)")
        return dataclasses.replace(base, **overrides)

    def with_model(self, search_size: int | None = None, fusion: str | None = None) -> TrainConfig:
        """This config with another scene crop size (network and samples alike) or buffer fusion."""
        cfg = self
        if search_size is not None:
            if search_size < self.model.exemplar_size:
                raise TrainingError(f"--search-size {search_size} is smaller than the exemplar ({self.model.exemplar_size})")
            cfg = dataclasses.replace(
                cfg,
                model=dataclasses.replace(cfg.model, search_size=search_size),
                samples=dataclasses.replace(cfg.samples, search_size=search_size),
            )
        if fusion is not None:
            if fusion not in ("attention", "shared", "mean"):
                raise TrainingError(f"unknown fusion {fusion!r}")
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, fusion=fusion))  # type: ignore[arg-type]
        return cfg


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    return asdict(cfg)


def config_from_dict(d: dict[str, Any]) -> TrainConfig:
    d = dict(d)
    model = ModelConfig(**d.pop("model"))
    samples = d.pop("samples")
    samples["distractor_counts"] = tuple(samples["distractor_counts"])
    d["hold_out"] = tuple(d.get("hold_out", ()))
    return TrainConfig(model=model, samples=SampleConfig(**samples), loss=LossConfig(**d.pop("loss")), **d)


# ---------------------------------------------------------------------------------------------------
# Distributed setup


@dataclass(frozen=True)
class DistInfo:
    world_size: int
    rank: int

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed(env: dict[str, str] | None = None) -> DistInfo:
    """Join the torchrun process group when WORLD_SIZE > 1 (gloo backend: CPU); otherwise a no-op."""
    env = dict(os.environ) if env is None else env
    world = int(env.get("WORLD_SIZE", "1"))
    rank = int(env.get("RANK", "0"))
    if world > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("gloo", rank=rank, world_size=world)
    return DistInfo(world, rank)


def teardown_distributed(info: DistInfo) -> None:
    if info.world_size > 1:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()


# ---------------------------------------------------------------------------------------------------
# Checkpoints


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write-temp-then-rename, so a crash never leaves a half-written checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise TrainingError(f"checkpoint not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # corrupt files raise many types
        raise TrainingError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(blob, dict) or "state_dict" not in blob or "train_config" not in blob:
        raise TrainingError(f"{path} is not a BOBBY2 training checkpoint")
    return blob


def model_from_checkpoint(path: Path, **model_overrides: Any) -> tuple[Bobby2Pi | Bobby2Paper, dict[str, Any]]:
    """The model of a checkpoint, in eval mode; `model_overrides` replace ModelConfig fields that no
    trained weight depends on (e.g. box_from)."""
    blob = load_checkpoint(path)
    cfg = config_from_dict(blob["train_config"])
    model_cfg = dataclasses.replace(cfg.model, **model_overrides) if model_overrides else cfg.model
    model = build_model(model_cfg)
    model.load_state_dict(blob["state_dict"])
    return model.eval(), blob


# ---------------------------------------------------------------------------------------------------
# Model set-up


def init_model(cfg: TrainConfig, init: Path | None) -> Bobby2Pi | Bobby2Paper:
    model = build_model(cfg.model)
    if isinstance(model, Bobby2Pi):
        if init is None and not DEFAULT_NANOTRACK.is_file():
            # A fresh clone has no ../shared: train anyway (the commands must run out of the box), but
            # from random weights, which will not track well; say where the real start comes from.
            log.warning("pi config: no NanoTrack v2 weights at %s (give --init nanotrackv2.pth, published with "
                        "NanoTrack in github.com/HonglinChu/SiamTrackers, Apache-2.0): backbone and head start "
                        "random and the result will not track well", DEFAULT_NANOTRACK)
            return model.eval()
        state = read_nanotrack_checkpoint(init or DEFAULT_NANOTRACK)
        load_nanotrack_state(model.backbone, model.head, state)
    elif cfg.model.backbone == "siamfc":
        load_siamfc_features(model, init or DEFAULT_SIAMFC)
    elif init is not None:
        try:
            sd = torch.load(init, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise TrainingError(f"cannot read AlexNet weights {init}: {exc}") from exc
        load_alexnet_features(model, sd)
    else:
        log.warning("paper config without --init: the AlexNet features stay at random initialisation")
    return model.eval()


def _param_groups(model: Bobby2Pi | Bobby2Paper, cfg: TrainConfig) -> list[dict[str, Any]]:
    if isinstance(model, Bobby2Pi):
        groups = model.trainable_groups(cfg.head_lr_scale, cfg.head_parts)
    else:
        groups = [{"params": [*model.mix.parameters(), *model.fc.parameters()], "lr_scale": 1.0}]
    out: list[dict[str, Any]] = []
    for g in groups:
        scale = float(g["lr_scale"])  # type: ignore[arg-type]
        out.append({"params": g["params"], "lr": cfg.lr * scale, "lr_scale": scale})
    return out


def one_cycle_factor(progress: float) -> float:
    """lr multiplier at `progress` (0..1) of the budget: 1/25 -> 1 over 30 %, cosine to 1e-4 (OneCycleLR's shape)."""
    p = min(max(progress, 0.0), 1.0)
    start, end, warm = 1.0 / 25.0, 1.0e-4, 0.3
    if p < warm:
        return start + (1.0 - start) * (1.0 - math.cos(math.pi * p / warm)) / 2.0
    return end + (1.0 - end) * (1.0 + math.cos(math.pi * (p - warm) / (1.0 - warm))) / 2.0


def _frozen_extractor(model: Bobby2Pi | Bobby2Paper) -> nn.Module:
    if isinstance(model, Bobby2Pi):
        return model.backbone
    return nn.Sequential(model.normalize, model.backbone)


class _Trainable(nn.Module):
    """The part DDP wraps: feature-level forward (the backbone is frozen and runs in onnxruntime)."""

    def __init__(self, model: Bobby2Pi | Bobby2Paper) -> None:
        super().__init__()
        self.model = model

    def forward(self, xf: torch.Tensor, zbuf: torch.Tensor, zmask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.model.track_features(xf, zbuf, zmask)
        if isinstance(self.model, Bobby2Pi):
            assert hasattr(out, "cls_logits")
            return out.cls_logits, out.loc, out.obj_logit  # type: ignore[union-attr]
        return out.box, out.obj_logits  # type: ignore[union-attr]


# ---------------------------------------------------------------------------------------------------
# The loop


@dataclass
class _State:
    step: int = 0
    round: int = 0
    elapsed: float = 0.0
    best_ao: float = -1.0
    history: list[dict[str, Any]] = field(default_factory=list)


def train(
    cfg: TrainConfig,
    data: Path,
    extra: Path | Sequence[Path] | None,
    out: Path,
    init: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    sequences: tuple[list[SequenceLike], list[SequenceLike]] | None = None,
) -> dict[str, Any]:
    """Train until `cfg.minutes` have passed in this invocation; returns the final state summary."""
    import cv2

    torch.set_num_threads(cfg.threads)
    cv2.setNumThreads(1)
    dist_info = setup_distributed()
    try:
        return _train(cfg, data, extra, out, init, resume, progress, sequences, dist_info)
    finally:
        teardown_distributed(dist_info)


def _train(
    cfg: TrainConfig,
    data: Path,
    extra: Path | Sequence[Path] | None,
    out: Path,
    init: Path | None,
    resume: bool,
    progress: bool,
    sequences: tuple[list[SequenceLike], list[SequenceLike]] | None,
    dist_info: DistInfo,
) -> dict[str, Any]:
    from tracker.training.validate import validate

    seed = cfg.seed + 1000 * dist_info.rank
    torch.manual_seed(seed)
    np.random.seed(seed % (1 << 32))
    train_seqs, val_seqs = sequences if sequences is not None else load_sequences(data, extra)
    if cfg.hold_out:
        unknown = sorted(set(cfg.hold_out) - {s.name for s in train_seqs})
        if unknown:
            raise TrainingError(f"--hold-out {','.join(unknown)}: not a training clip of these datasets")
        train_seqs = [s for s in train_seqs if s.name not in cfg.hold_out]
        log.info("held out of training (an experiment's own check set): %s", ", ".join(cfg.hold_out))
    synthetic = make_synthetic(train_seqs, cfg.synthetic_sequences, cfg.seed + 17)
    log.info("training on %d real + %d synthetic sequences; validating on %d", len(train_seqs), len(synthetic), len(val_seqs))

    model = init_model(cfg, init)
    state = _State()
    trainable = _Trainable(model)
    groups = _param_groups(model, cfg)
    optimizer = torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    last_path, best_path = out / "last.pt", out / "best.pt"
    if resume:
        blob = load_checkpoint(last_path)
        model.load_state_dict(blob["state_dict"])
        optimizer.load_state_dict(blob["optimizer"])
        state = _State(**blob["state"])
        torch.set_rng_state(blob["torch_rng"])
        log.info("resumed from %s at step %d (round %d, best AO %.3f)", last_path, state.step, state.round, state.best_ao)
    module: nn.Module = trainable
    if dist_info.world_size > 1:
        module = nn.parallel.DistributedDataParallel(trainable, find_unused_parameters=True)

    extractor = FeatureExtractor(_frozen_extractor(model), out / f"work_rank{dist_info.rank}", cfg.threads)
    builder = RoundBuilder(train_seqs, synthetic, extractor, cfg.samples)
    val_seqs_used = [s.head(cfg.val_max_frames) if cfg.val_max_frames and hasattr(s, "head") else s for s in val_seqs]
    points = None
    if isinstance(model, Bobby2Pi):
        points = grid_points(model.score_size, model.stride, model.score_offset)

    def payload() -> dict[str, Any]:
        return {
            "train_config": config_to_dict(cfg),
            "state_dict": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "state": asdict(state),
            "torch_rng": torch.get_rng_state(),
            "data": {"train": [s.name for s in train_seqs], "val": [s.name for s in val_seqs], "synthetic": len(synthetic)},
        }

    def set_train_mode() -> None:
        # paper: the head's dropout trains (the backbone is frozen, in onnxruntime); pi stays in eval
        # mode throughout (NanoTrack's BatchNorm statistics must not move)
        if isinstance(model, Bobby2Paper):
            model.mix.train()
            model.fc.train()

    def run_validation() -> None:
        if not dist_info.main or not val_seqs_used:
            return
        t0 = time.monotonic()
        model.eval()
        summary = validate(model, extractor, val_seqs_used)
        set_train_mode()
        rec = {"step": state.step, "round": state.round, "elapsed_min": state.elapsed / 60, **summary.as_dict()}
        rec["val_seconds"] = time.monotonic() - t0
        state.history.append(rec)
        log.info("validation step %d: AO %.3f SR50 %.3f SR75 %.3f TPR %s (%.0f s)", state.step, summary.AO, summary.SR50, summary.SR75, summary.TPR, rec["val_seconds"])
        if cfg.keep_snapshots:
            save_checkpoint(out / f"step{state.step:06d}.pt", payload())
        ao = float(summary.AO)
        if ao > state.best_ao:
            state.best_ao = ao
            save_checkpoint(best_path, payload())
            log.info("new best AO %.3f -> %s", summary.AO, best_path)

    budget = cfg.minutes * 60.0
    start = time.monotonic()
    base_elapsed = state.elapsed
    last_ckpt = last_val = time.monotonic()
    if state.step == 0:
        run_validation()  # the untrained fusion: NanoTrack's behaviour, the baseline to beat
        last_val = time.monotonic()
    set_train_mode()
    rounds: list[FeatureRound] = []
    first_step = state.step  # every invocation trains at least one batch, however small the budget
    bar = tqdm(total=int(budget), desc=f"train {cfg.model.variant}", unit="s", disable=not (progress and dist_info.main))

    def tick() -> float:
        spent = time.monotonic() - start
        state.elapsed = base_elapsed + spent
        bar.n = min(int(spent), int(budget))
        bar.refresh()
        return spent

    while tick() < budget or state.step == first_step:
        rnd_seed = (cfg.seed * 1_000_003 + state.round * 7919 + dist_info.rank * 104_729) % (1 << 31)
        rounds.append(builder.build(cfg.round_samples, rnd_seed, progress=progress and dist_info.main))
        rounds = rounds[-cfg.keep_rounds :]
        pool = concat_rounds(rounds) if len(rounds) > 1 else rounds[0]
        state.round += 1
        gen = torch.Generator().manual_seed(rnd_seed)
        for _ in range(cfg.epochs_per_round):
            order = torch.randperm(len(pool), generator=gen)
            for b in range(0, len(order) - cfg.batch_size + 1, cfg.batch_size):
                xf, zbuf, zmask, box, present = pool.batch(order[b : b + cfg.batch_size])
                outputs = module(xf, zbuf, zmask)
                if points is not None:
                    terms = pi_loss(outputs[0], outputs[1], outputs[2], box, present, points, cfg.loss)
                else:
                    terms = paper_loss(outputs[0], outputs[1], box, present, cfg.loss, float(cfg.model.search_size))
                if cfg.lr_schedule == "onecycle":
                    factor = one_cycle_factor((state.elapsed - base_elapsed) / budget)  # over this invocation
                    for g in optimizer.param_groups:
                        g["lr"] = cfg.lr * float(g.get("lr_scale", 1.0)) * factor
                optimizer.zero_grad(set_to_none=True)
                terms.total.backward()
                nn.utils.clip_grad_norm_([p for g in groups for p in g["params"]], 5.0)
                optimizer.step()
                state.step += 1
                if state.step % 10 == 0:
                    bar.set_postfix({k: f"{v:.3f}" for k, v in terms.as_floats().items()}, refresh=False)
                if state.step % 50 == 0:
                    log.info("step %d round %d: %s", state.step, state.round, {k: round(v, 4) for k, v in terms.as_floats().items()})
                now = time.monotonic()
                if now - last_val > cfg.validate_minutes * 60:
                    tick()
                    run_validation()
                    last_val = time.monotonic()
                if now - last_ckpt > cfg.checkpoint_minutes * 60 and dist_info.main:
                    tick()
                    save_checkpoint(last_path, payload())
                    last_ckpt = time.monotonic()
                if tick() >= budget and state.step > first_step:
                    break
            if tick() >= budget and state.step > first_step:
                break
    bar.close()
    tick()
    run_validation()
    model.eval()
    if dist_info.main:
        save_checkpoint(last_path, payload())
        if not best_path.exists():
            save_checkpoint(best_path, payload())
    return {"step": state.step, "round": state.round, "best_ao": state.best_ao, "history": state.history, "elapsed": state.elapsed}


def lr_is_finite(cfg: TrainConfig) -> bool:
    return math.isfinite(cfg.lr) and cfg.lr > 0
