"""``tu3-follow eval --robust``: the flags of the robust protocol and what the command prints and writes.

Kept apart from tracker/eval_cli.py so that the single-run command stays as it was and this one's
options, output and plot live in one place. eval_cli parses the data set, split and tracker specs
(shared by both modes) and hands them here.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence as SequenceOf
from pathlib import Path
from typing import Any

from tracker.datasets import Sequence
from tracker.robust.bootstrap import RESAMPLES
from tracker.robust.protocol import ProtocolError, run_protocol
from tracker.robust.report import RobustReport, format_report
from tracker.robust.specs import BuildConfig, TrackerSpec
from tracker.robust.variants import PRESETS, VariantError, parse_variants


def variants_arg(text: str) -> str:
    """argparse type of ``--variants``: checked now (exit 2 naming it), kept as text."""
    try:
        parse_variants(text)
    except VariantError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    return text


def _positive(text: str) -> int:
    from tracker.evaluation import positive_int

    return positive_int(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The robust protocol's options (in their own group of ``eval --help``)."""
    g = parser.add_argument_group(
        "robust protocol",
        "Many runs per video instead of one: the first box shifted and scaled (OTB SRE) and later starts "
        "(TRE), scored GOT-10k style, pooled and per video, with paired bootstrap intervals against a "
        "baseline. --variants, --baseline and --plot-runs imply --robust.",
    )
    presets = "; ".join(f"{k} = {','.join(v)}" for k, v in PRESETS.items())
    g.add_argument("--robust", action="store_true", help="run the robust protocol (default variants: robust)")
    g.add_argument(
        "--variants",
        type=variants_arg,
        metavar="LIST",
        help=f"a preset or a comma-separated list of presets and variants (shift-DIR with DIR in l,r,u,d,ul,ur,dl,dr: "
        f"10%% of w/h; scale-F about the centre; tre-K/N: start at K/N of the clip). Presets: {presets}",
    )
    g.add_argument(
        "--workers", type=_positive, default=1, metavar="N",
        help="run this many runs at once in separate processes (each tracker at --threads, default 1; "
        "2 on a 2-core machine)",
    )
    g.add_argument(
        "--baseline", metavar="SPEC",
        help="one of --trackers: print every other tracker minus it (AO, SR75, TPR, TNR, wrong) with 95%% "
        "paired-bootstrap intervals over videos",
    )
    g.add_argument("--resamples", type=_positive, default=RESAMPLES, metavar="B",
                   help=f"bootstrap resamples (default {RESAMPLES}; seed fixed at 0)")
    g.add_argument("--cache", type=Path, metavar="DIR",
                   help="where finished runs are kept and re-used (default ~/.cache/tu3-follow/robust)")
    g.add_argument("--no-cache", action="store_true", help="compute every run and keep none")
    g.add_argument("--plot-runs", type=Path, metavar="PNG",
                   help="write the runs plot here (default: beside --report as <report>.runs.png)")


def wants_robust(args: argparse.Namespace) -> bool:
    return bool(args.robust or args.variants or args.baseline or args.plot_runs)


def check_unused(args: argparse.Namespace) -> str | None:
    """A one-line complaint when a robust-only flag is given to a single-run eval, else None."""
    for flag, given in (("--workers", args.workers != 1), ("--cache", args.cache is not None),
                        ("--no-cache", args.no_cache), ("--resamples", args.resamples != RESAMPLES)):
        if given:
            return f"{flag} needs --robust"
    return None


def runs_plot_path(args: argparse.Namespace) -> Path:
    return Path(args.plot_runs) if args.plot_runs else Path(args.report).with_suffix(".runs.png")


def write_plots(report: RobustReport, args: argparse.Namespace, title: str) -> list[Path]:
    """The runs plot (always) and the pooled success plot (with --plot)."""
    from tracker.plots import runs_plot, success_plot

    dots = {t.label: {v: [r.summary.AO for r in t.runs if r.video == v] for v in report.videos} for t in report.trackers}
    bands = {t.label: (t.curve, t.curve_low, t.curve_high) for t in report.trackers}
    written = [runs_plot(report.videos, dots, bands, runs_plot_path(args), title=title)]
    if args.plot:
        written.append(success_plot({t.label: t.curve for t in report.trackers}, args.plot, title=title))
    return written


def run(
    args: argparse.Namespace,
    specs: SequenceOf[TrackerSpec],
    sequences: SequenceOf[Sequence],
    roots: SequenceOf[Path],
    config_extra: dict[str, Any],
) -> int:
    """The robust eval; returns the exit code (2 for input that cannot run, 1 if no tracker had results)."""
    from tracker.evaluation import environment
    from tracker.plots import PlotError

    config = BuildConfig(threads=args.threads, nano_dir=args.nano_dir, bobby2_model=getattr(args, "bobby2_model", None))
    variants = args.variants or "robust"
    try:
        report = run_protocol(
            specs,
            sequences,
            variants=variants,
            workers=args.workers,
            baseline=args.baseline.strip().lower() if args.baseline else None,
            config=config,
            max_frames=args.max_frames,
            cache_dir=args.cache,
            use_cache=not args.no_cache,
            progress=not args.no_progress,
            results_dir=args.results,
            resamples=args.resamples,
        )
    except ProtocolError as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    data = {
        **report.as_dict(),
        "dataset": ", ".join(str(Path(r).resolve()) for r in roots),
        "sequences": [s.name for s in sequences],
        "config": {
            **config_extra,
            "variants": variants,
            "workers": args.workers,
            "threads": args.threads,
            "max_frames": args.max_frames,
            "specs": {s.label: {"tracker": s.name, "overrides": s.params} for s in specs},
        },
        "environment": environment(),
    }
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    print(format_report(report))
    print(f"report: {args.report}")
    if report.trackers:
        title = f"{' + '.join(Path(r).name for r in roots)}: {len(sequences)} videos x {len(report.variants)} runs"
        try:
            for path in write_plots(report, args, title):
                print(f"plot: {path}")
        except PlotError as exc:
            print(f"eval: {exc}", file=sys.stderr)
            return 1
    return 0 if report.trackers else 1
