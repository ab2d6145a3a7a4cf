"""The shared frame of the per-video measurements that inform a design choice (tracker/candidates.py,
tracker/absence_causes.py): run the shipped bobby2 over the robust protocol's starts of the clips of a
non-test split, sum each video's counts over its runs, and the command line around that."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol, TypeVar

from tracker.base import TrackerError, TrackerUnavailable
from tracker.datasets import DatasetError
from tracker.datasets import Sequence as Clip


class Counts(Protocol):
    """A frozen dataclass of one video's counts that adds (runs of a video, or videos into "all")."""

    @property
    def video(self) -> str: ...

    @property
    def runs(self) -> int: ...

    def __add__(self, other: Any) -> Any: ...


C = TypeVar("C", bound=Counts)


def measure(
    build: Callable[[], object], clips: Sequence[Clip], variants: str, empty: Callable[[str], C],
    count_run: Callable[[object, Clip, int, tuple[float, float, float, float]], C],
    progress: Callable[[C], None] | None = None,
) -> list[C]:
    """Per video, `count_run(tracker, clip, start frame, start box)` summed over the starts of
    `variants` (tracker/robust/variants.py names), a fresh tracker from `build()` each run."""
    from tracker.robust.protocol import plan_starts
    from tracker.robust.variants import parse_variants

    starts, _ = plan_starts(clips, parse_variants(variants))
    rows = []
    for clip in clips:
        total = empty(clip.name)
        for st in starts[clip.name]:
            total = total + count_run(build(), clip, st.index, st.box)
        rows.append(total)
        if progress is not None:
            progress(total)
    return rows


def add_arguments(parser: argparse.ArgumentParser, variants: str) -> None:
    """--dataset, --split (never a test set), --variants (default `variants`), --tracker, --report."""
    parser.add_argument("--dataset", type=Path, action="append", required=True, metavar="DIR",
                        help="GOT-10k-layout folder (repeatable)")
    parser.add_argument("--split", default="dev", choices=("train", "validation", "dev"),
                        help="part of the fixed split (never a test set: this measurement informs a design choice)")
    parser.add_argument("--variants", default=variants, help=f"robust-protocol starts (default {variants})")
    parser.add_argument("--tracker", default="bobby2", choices=("bobby2", "bobby2-int8"), help="shipped model (default bobby2)")
    parser.add_argument("--report", type=Path, help="also write the counts as JSON here")


def run(
    args: argparse.Namespace, name: str,
    measure_clips: Callable[[Callable[[], object], Sequence[Clip], str], list[C]],
    table: Callable[[Sequence[C]], str],
) -> int:
    """Open the datasets of `args`, keep the split's clips, `measure_clips(build, clips, variants)`,
    print `table(rows)` and write the report. Bad input (a missing folder, an unknown variant, no
    model): one line naming it, prefixed `name:`, exit status 2."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from tracker.datasets import open_dataset
    from tracker.eval_cli import in_split
    from tracker.registry import build_tracker
    from tracker.robust.variants import VariantError

    try:
        clips = in_split([c for root in args.dataset for c in open_dataset(root, None)], args.split)
        build_tracker(args.tracker)  # fail early on a missing model
        rows = measure_clips(lambda: build_tracker(args.tracker), clips, args.variants)
    except (DatasetError, TrackerUnavailable, TrackerError, VariantError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    print(table(rows))
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps([asdict(r) for r in rows], indent=2) + "\n", encoding="utf-8")  # type: ignore[call-overload]
    return 0


def format_counts(
    rows: Sequence[C], total: C, columns: Sequence[str], heads: Sequence[str], rate_head: str,
    rate: Callable[[C], float], shown: Callable[[C], bool], legend: str,
) -> str:
    """A table of per-video counts: the rows `shown(row)` keeps, then `total` plus every row, each with
    its `columns` (under `heads`) and `rate(row)`, then the `legend` line."""
    head = f"{'video':<26}{'runs':>5}" + "".join(f"{h:>10}" for h in heads) + f"{rate_head:>7}"
    lines = [head, "-" * len(head)]

    def line(name: str, row: Any) -> str:
        return f"{name:<26}{row.runs:>5}" + "".join(f"{getattr(row, c):>10}" for c in columns) + f"{rate(row):>7.3f}"

    for r in rows:
        total = total + r
        if shown(r):
            lines.append(line(r.video, r))
    lines.append(line("all", total))
    lines.append(legend)
    return "\n".join(lines)


def main(
    argv: Sequence[str] | None, name: str, description: str, example: str,
    measure_clips: Callable[..., list[C]], table: Callable[[Sequence[C]], str], variants: str = "quick",
) -> int:
    """The command line of a measurement module (``python -m tracker.<name>``): the shared arguments,
    progress lines on stderr, the table on stdout. `measure_clips(build, clips, variants, progress=)`."""
    parser = argparse.ArgumentParser(prog=f"python -m tracker.{name}", description=description, epilog=f"example: {example}")
    add_arguments(parser, variants=variants)
    args = parser.parse_args(argv)
    return run(
        args, name,
        lambda build, clips, chosen: measure_clips(build, clips, chosen, progress=lambda text: print(text, file=sys.stderr)),
        table,
    )
