"""`tu3-follow train`: train a BOBBY2 configuration (torch is imported inside run() only)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", choices=("pi", "paper"), default="pi", help="model configuration")
    from tracker.datasets import default_help

    parser.add_argument("--data", type=Path, metavar="DIR", help=f"GOT-10k-layout root ({default_help()})")
    parser.add_argument(
        "--extra",
        type=Path,
        action="append",
        default=None,
        help="another training root, repeatable (its test and validation videos are left out, as in --data)",
    )
    parser.add_argument("--out", type=Path, required=True, help="run folder: last.pt, best.pt, history.json")
    parser.add_argument("--minutes", type=float, default=60.0, help="wall-clock budget of this invocation")
    parser.add_argument("--resume", action="store_true", help="continue from <out>/last.pt")
    parser.add_argument(
        "--init",
        type=Path,
        default=None,
        help="initial weights: pi = NanoTrack v2 .pth (default ../shared/peers/...), paper = SiamFC AlexNet .pth (default ../shared/peers/siamfc/...)",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed: the same seed and data give the same run (default 0)")
    parser.add_argument("--threads", type=int, default=1, help="torch / onnxruntime threads")
    parser.add_argument("--round-samples", type=int, default=None, help="samples per feature round")
    parser.add_argument(
        "--epochs-per-round", type=int, default=None, help="passes over each feature round (default 2; more when rounds are slow to build)"
    )
    parser.add_argument("--synthetic", type=int, default=None, help="synthetic sequences")
    parser.add_argument("--val-max-frames", type=int, default=None, help="cap frames per validation video")
    parser.add_argument("--validate-minutes", type=float, default=None, help="minutes between validations")
    parser.add_argument("--head-lr-scale", type=float, default=None, help="pi: NanoTrack head lr / lr (0 = frozen)")
    parser.add_argument("--head-parts", choices=("all", "cls"), default=None,
                        help="pi: which part of NanoTrack's head --head-lr-scale trains: all, or cls (the box tower stays frozen)")
    parser.add_argument("--paste-prob", type=float, default=None,
                        help="pi: share of scene crops with another clip's target pasted in as a look-alike, 0..1 (default 0)")
    parser.add_argument("--scale-jitter", type=float, default=None,
                        help="pi: scene crops zoomed by exp(U(-J, J)), so targets appear 1/e^J..e^J of their usual size "
                        "in the crop (default 0.3; 0.7 also shows them as small as a widened re-detection window does)")
    parser.add_argument("--shift-sigma", type=float, default=None,
                        help="pi: scene-crop shift, a normal of this fraction of the search side clipped at 2.5 sigma "
                        "(default 0.12: targets within 0.3 of the side from the centre; 0.2 reaches the window's edge)")
    parser.add_argument("--hold-out", default=None, metavar="NAMES",
                        help="comma-separated training clips this run leaves out, to check on afterwards (e.g. otb_Bolt,group1_3)")
    parser.add_argument("--search-size", type=int, default=None, help="pi: scene crop side in pixels (default 255)")
    parser.add_argument(
        "--fusion", choices=("attention", "shared", "mean"), default=None, help="pi: buffer fusion (default attention)"
    )
    parser.add_argument("--lr", type=float, default=None, help="peak learning rate (pi 1e-3, paper 3e-4)")
    parser.add_argument(
        "--lr-schedule",
        choices=("constant", "onecycle"),
        default=None,
        help="constant, or the one-cycle policy over --minutes (the paper's; restarts on --resume)",
    )
    parser.add_argument("--keep-snapshots", action="store_true", help="keep every validated checkpoint as step<N>.pt")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar (logs only)")


def run(args: argparse.Namespace) -> int:
    from tracker.training import TrainingError
    from tracker.training.train import TrainConfig, train

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides: dict[str, object] = {"minutes": args.minutes, "seed": args.seed, "threads": args.threads}
    if args.keep_snapshots:
        overrides["keep_snapshots"] = True
    for arg, key in (
        ("round_samples", "round_samples"),
        ("epochs_per_round", "epochs_per_round"),
        ("synthetic", "synthetic_sequences"),
        ("val_max_frames", "val_max_frames"),
        ("validate_minutes", "validate_minutes"),
        ("head_lr_scale", "head_lr_scale"),
        ("head_parts", "head_parts"),
        ("lr", "lr"),
        ("lr_schedule", "lr_schedule"),
    ):
        value = getattr(args, arg)
        if value is not None:
            overrides[key] = value
    from tracker.datasets import DatasetError, default_dataset

    try:
        data = args.data if args.data is not None else default_dataset()
    except DatasetError as exc:
        log.error("%s", exc)
        return 2
    try:
        cfg = TrainConfig.for_variant(args.config, **overrides)
        cfg = cfg.with_model(search_size=args.search_size, fusion=args.fusion)
        if args.hold_out:
            cfg = dataclasses.replace(cfg, hold_out=tuple(n.strip() for n in args.hold_out.split(",") if n.strip()))
        samples: dict[str, Any] = {}
        for field, top in (("paste_prob", 1.0), ("scale_jitter", 1.5), ("shift_sigma", 0.4)):  # SampleConfig fields the CLI sets
            value = getattr(args, field)
            if value is not None:
                if not 0.0 <= value <= top:
                    raise TrainingError(f"--{field.replace('_', '-')} must be within 0..{top:g}, got {value}")
                samples[field] = value
        cfg = dataclasses.replace(cfg, samples=dataclasses.replace(cfg.samples, **samples))
        result = train(cfg, data, args.extra, args.out, init=args.init, resume=args.resume, progress=not args.no_progress)
    except TrainingError as exc:
        log.error("%s", exc)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "history.json").write_text(json.dumps(result, indent=2, default=str))
    print(f"trained {args.config}: {result['step']} steps, {result['round']} rounds, best validation AO {result['best_ao']:.3f}")
    print(f"checkpoints: {args.out / 'best.pt'} (best), {args.out / 'last.pt'} (last)")
    return 0
