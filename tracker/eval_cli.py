"""``tu3-follow eval``: score trackers on annotated footage (the command line of tracker/evaluation.py).

Apart from evaluation.py because it also reads the project's fixed split (``--split``, from
tracker/training/split.py), and training code calls `evaluate()`: one module doing both would make
tracker.training and tracker.evaluation import each other.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tracker.base import TrackerError
from tracker.datasets import DatasetError, Sequence, default_dataset, open_dataset
from tracker.evaluation import environment, evaluate_many, format_table, positive_int

SPLITS = ("train", "validation", "dev", "test", "aerial")


def in_split(sequences: list[Sequence], split: str | None) -> list[Sequence]:
    """The sequences of one part of tracker/training/split.py's fixed split (all when `split` is None).

    A copy built by tracker/testset.py belongs where the clip it was made from does (`Sequence.source_clip`)."""
    if split is None:
        return sequences
    from tracker.training.split import AERIAL_TEST_VIDEOS, is_test, is_validation

    keep = {
        "train": lambda n: not is_test(n) and not is_validation(n),
        "validation": is_validation,
        "dev": lambda n: not is_test(n),
        "test": is_test,
        "aerial": lambda n: n in AERIAL_TEST_VIDEOS,
    }[split]
    chosen = [s for s in sequences if keep(s.source_clip)]
    if not chosen:
        raise DatasetError(f"--split {split}: none of the {len(sequences)} sequences belongs to it")
    return chosen


def bobby2_overrides(items: list[str]) -> dict[str, Any]:
    """``--set`` items -> overrides, typed and named now. Their ranges are checked per tracker by
    `parse_specs` (a bobby2 name by Bobby2Params' rules, a bobby2-paper name by its own when built):
    one rule for all would refuse e.g. ``beta_max=1`` for bobby2-paper, which has no anchor slots."""
    if not items:
        return {}
    from tracker.bobby2.params import parse_overrides

    return parse_overrides(items)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tracker.datasets import default_help
    from tracker.registry import TRACKER_NAMES
    from tracker.robust import cli as robust_cli
    from tracker.robust.specs import spec_list

    parser.add_argument("--dataset", type=Path, metavar="DIR", action="append",
                        help=f"GOT-10k, OTB, UAV123 or LaSOT folder, repeatable to pool several ({default_help()})")
    parser.add_argument(
        "--split",
        choices=SPLITS,
        help="keep only the clips of one part of the project's fixed split of videos: train, validation, "
        "dev (train + validation: what may choose a setting), test (either held-out test set) or aerial "
        "(the aerial test set of ../shared/data/sot_more alone)",
    )
    parser.add_argument(
        "--trackers",
        type=spec_list,
        default="kcf,csrt,nano",
        help=f"comma-separated tracker specs: a name ({', '.join(TRACKER_NAMES)}), for the bobby2 names "
        "optionally with :key=value overrides of --set's keys, e.g. bobby2,bobby2:anchor_slots=1:xi=0 "
        "(two configurations of one tracker in one run; the spec is its label), or with :model=<stem> another "
        "export, e.g. bobby2,bobby2:model=runs/x/bobby2_pi (a checkpoint against the shipped model, paired)",
    )
    parser.add_argument("--report", type=Path, required=True, help="write the JSON report here")
    parser.add_argument("--plot", type=Path, help="write the success plot PNG here")
    parser.add_argument("--results", type=Path, help="write GOT-10k result files under this folder")
    parser.add_argument("--threads", type=positive_int, default=1, help="CPU threads per tracker (default 1)")
    parser.add_argument("--sequences", help="comma-separated sequence names (default: all)")
    parser.add_argument(
        "--max-frames", type=positive_int, help="use only the first N frames of each sequence"
    )
    parser.add_argument(
        "--nano-dir",
        type=Path,
        help="NanoTrack v2 model folder (default: $TU3_NANOTRACK_DIR or ../shared/peers/nanotrack/v2)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="run the bobby2 names with one of their run-time parameters changed, e.g. --set anchor_slots=1 "
        "(repeatable; the names are those of `tu3-follow experiment --set`)",
    )
    parser.add_argument(
        "--bobby2-model",
        type=Path,
        help="model stem the bobby2 names run instead of the shipped one (e.g. an exported checkpoint)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    robust_cli.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from tracker.plots import PlotError, success_plot
    from tracker.registry import parse_names
    from tracker.robust import cli as robust_cli
    from tracker.robust.specs import BuildConfig, SpecError, parse_specs

    robust = robust_cli.wants_robust(args)
    unused = None if robust else robust_cli.check_unused(args)
    if unused:
        print(f"eval: {unused}", file=sys.stderr)
        return 2
    wanted = parse_names(args.sequences, lower=False) if args.sequences else None
    try:
        overrides = bobby2_overrides(getattr(args, "set", []))
        specs = parse_specs(args.trackers, overrides)
        roots = args.dataset or [default_dataset()]
        sequences = [s for root in roots for s in open_dataset(root, wanted if len(roots) == 1 else None)]
        if len(roots) > 1 and wanted is not None:
            sequences = [s for s in sequences if s.name in wanted]
            missing = sorted(set(wanted) - {s.name for s in sequences})
            if missing:
                raise DatasetError(f"--sequences: {', '.join(missing)} in none of the --dataset folders")
        sequences = in_split(sequences, getattr(args, "split", None))
    except SpecError as exc:
        print(f"eval: --trackers: {exc}", file=sys.stderr)
        return 2
    except (DatasetError, TrackerError) as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    config_extra = {
        "split": getattr(args, "split", None),
        "bobby2_params": overrides,
        "nano_dir": str(args.nano_dir) if args.nano_dir else None,
        "bobby2_model": str(args.bobby2_model) if getattr(args, "bobby2_model", None) else None,
    }
    if robust:
        return robust_cli.run(args, specs, sequences, roots, config_extra)
    by_label = {s.label: s for s in specs}
    config = BuildConfig(threads=args.threads, nano_dir=args.nano_dir, bobby2_model=getattr(args, "bobby2_model", None))
    results, skipped = evaluate_many(
        list(by_label),
        sequences,
        build=lambda label: by_label[label].build(config),
        max_frames=args.max_frames,
        results_dir=args.results,
        progress=not args.no_progress,
    )
    report = {
        "trackers": results,
        "skipped": skipped,
        "dataset": ", ".join(str(Path(r).resolve()) for r in roots),
        "sequences": [s.name for s in sequences],
        "config": {
            "split": getattr(args, "split", None),
            "bobby2_params": overrides,
            "threads": args.threads,
            "max_frames": args.max_frames,
            "nano_dir": str(args.nano_dir) if args.nano_dir else None,
            "bobby2_model": str(args.bobby2_model) if getattr(args, "bobby2_model", None) else None,
            "protocol": "GOT-10k: init on first visible frame, init frame and absent frames excluded, "
            "frames pooled, boxes clipped to the image, only update() timed",
        },
        "environment": environment(),
    }
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    print(format_table(results, skipped))
    print(f"report: {args.report}")
    if args.plot:
        try:
            success_plot(
                {n: r["curve"] for n, r in results.items()},
                args.plot,
                title=f"Success plot: {' + '.join(Path(r).name for r in roots)} ({len(sequences)} sequences)",
            )
            print(f"plot: {args.plot}")
        except PlotError as exc:
            print(f"eval: {exc}", file=sys.stderr)
            return 1
    return 0 if results else 1
