"""The BOBBY2 paper's two run-time experiments, one command each: ``tu3-follow experiment ...``.

* ``distractors``: the exemplar buffer is explicitly filled with non-semantic distractors (background
  crops of the init frame, the target's size, away from it) in 0/25/50/75 % of its slots, and the
  success rate is reported at overlap 0.25/0.50/0.75/0.90 as in the paper's table. The other slots
  start as copies of the init exemplar, so the fraction holds from the first frame; after every
  buffer refresh the distractors are put back in the last slots (the FIFO would push them out).
* ``dropping``: every η-th frame is dropped (η in off/10/5/3/2); AO, SR50, the share of frames
  dropped and the measured speed-up (mean ``update()`` time without dropping / with) against the
  paper's formula SF = η / (η - 1).

Both go through `tracker.evaluation.evaluate` (the same protocol and metrics as ``tu3-follow eval``)
on the validation videos by default, print a table and write a JSON report.

``--tracker`` picks the tracker: the pi runtime (``bobby2``, ``bobby2-int8``: `tracker.bobby2.Bobby2Tracker`
on a model stem, ``--model`` to swap it) or the paper's BOBBY2 on SiamFC (``bobby2-paper``,
``bobby2-paper-fd30``: `tracker.paper.PaperTracker`, built as `tracker.registry` builds it for ``eval``;
``--set`` takes its names, tracker/paper/params.py). For PaperTracker the distractor slots are also
*held*: its refreshes rotate through slots 1..β-1 rather than shift a FIFO, so a held slot keeps the
new views in the other slots instead of swallowing them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tracker.base import Box, TrackerError, TrackerUnavailable, TrackResult
from tracker.datasets import DatasetError, Sequence, default_dataset, open_dataset
from tracker.registry import BOBBY2_NAMES as PI_NAMES
from tracker.registry import PAPER_NAMES

log = logging.getLogger(__name__)

DISTRACTOR_PERCENTS = (0, 25, 50, 75)
SR_THRESHOLDS = (0.25, 0.50, 0.75, 0.90)
ETAS: tuple[int | None, ...] = (None, 10, 5, 3, 2)


class ExperimentError(Exception):
    """An experiment cannot run as asked (bad option, too few buffer slots, no sequences)."""


# ----------------------------------------------------------------------------------- tracker wrappers
class ExemplarSlots(Protocol):
    """What the distractor experiment needs of a tracker's exemplar buffer (both tracker kinds).

    `tracker.paper.PaperTracker` is one itself; the pi runtime's `Bobby2Tracker` is seen through
    `Bobby2Slots` (its buffer object). Kernels are whatever the tracker's exemplar graph makes.
    """

    @property
    def active_slots(self) -> int:
        """Slots in use (β); slot 0 holds the init exemplar."""
        ...

    @property
    def refreshes(self) -> int:
        """Buffer refreshes since init (a change means the slots may have moved)."""
        ...

    def exemplar_kernel(self, frame: np.ndarray, box: Box) -> np.ndarray:
        """The exemplar kernel of `box` in `frame`."""
        ...

    def slot_kernel(self, index: int) -> np.ndarray:
        """A copy of slot `index`'s kernel."""
        ...

    def set_slot(self, index: int, kernel: np.ndarray, *, hold: bool = False) -> None:
        """Put `kernel` in slot `index`; `hold`: keep refreshes out of it where the tracker can."""
        ...


class Bobby2Slots:
    """`ExemplarSlots` of a pi-runtime `Bobby2Tracker` (its `ExemplarBuffer`; the tracker is not changed).

    `hold` is not needed there: a refresh shifts the FIFO, the wrapper puts the distractors back in the
    last slots, and slot 1 always has the newest view.
    """

    def __init__(self, tracker: Any) -> None:
        self.tracker = tracker

    @property
    def active_slots(self) -> int:
        return int(self.tracker.buffer.active)

    @property
    def refreshes(self) -> int:
        return int(self.tracker.buffer.refresh_count)

    def exemplar_kernel(self, frame: np.ndarray, box: Box) -> np.ndarray:
        return np.asarray(self.tracker.exemplar_features(frame, box), np.float32)

    def slot_kernel(self, index: int) -> np.ndarray:
        return np.asarray(self.tracker.buffer.zbuf[0, index]).copy()

    def set_slot(self, index: int, kernel: np.ndarray, *, hold: bool = False) -> None:
        self.tracker.buffer.set_slot(index, kernel)


def exemplar_slots(tracker: Any) -> ExemplarSlots:
    """The buffer view of `tracker`: a PaperTracker is its own, a Bobby2Tracker goes through `Bobby2Slots`."""
    from tracker.paper import PaperTracker

    if isinstance(tracker, PaperTracker):
        return tracker
    if hasattr(tracker, "buffer") and hasattr(tracker, "exemplar_features"):
        return Bobby2Slots(tracker)
    raise ExperimentError(f"{getattr(tracker, 'name', tracker)!r} has no exemplar buffer to put distractors in")


class DistractorBufferTracker:
    """Wraps a tracker with an exemplar buffer so that its last `n_distractors` slots hold background patches.

    Works for the pi runtime's `Bobby2Tracker` and bobby2-paper's `PaperTracker` alike (`ExemplarSlots`).
    """

    def __init__(self, tracker: Any, n_distractors: int, seed: int = 0) -> None:
        self.slots = exemplar_slots(tracker)
        active = self.slots.active_slots
        if not 0 <= n_distractors < active:
            raise ExperimentError(
                f"{n_distractors} distractor slots do not fit a buffer of {active} active slots "
                "(slot 0 must keep the init exemplar)"
            )
        self.inner = tracker
        self.name = f"{tracker.name}+{n_distractors}d"
        self.n = n_distractors
        self._rng = np.random.default_rng(seed)
        self._distractors: list[np.ndarray] = []
        self.distractor_boxes: list[Box] = []

    @property
    def last_timings(self) -> dict[str, float]:
        timings: dict[str, float] = self.inner.last_timings
        return timings

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.inner.init(frame, box)
        slots = self.slots
        first = slots.slot_kernel(0)
        for k in range(1, slots.active_slots):
            slots.set_slot(k, first)
        self.distractor_boxes = background_boxes(frame.shape[1], frame.shape[0], box, self.n, self._rng)
        self._distractors = [slots.exemplar_kernel(frame, b) for b in self.distractor_boxes]
        self._impose()

    def _impose(self) -> None:
        slots = self.slots
        for k, kernel in enumerate(self._distractors):
            slots.set_slot(slots.active_slots - 1 - k, kernel, hold=True)

    def update(self, frame: np.ndarray) -> TrackResult:
        before = self.slots.refreshes
        result: TrackResult = self.inner.update(frame)
        if self.slots.refreshes != before:
            self._impose()
        return result


def background_boxes(width: int, height: int, target: Box, n: int, rng: np.random.Generator) -> list[Box]:
    """`n` target-sized boxes inside the frame whose context crops miss the target (best effort)."""
    x, y, w, h = target
    w, h = min(w, width - 1.0), min(h, height - 1.0)
    # Keep clear of the target and the context around it (2x the box in each direction).
    keep_out = (x - 1.5 * w, y - 1.5 * h, x + 2.5 * w, y + 2.5 * h)
    boxes: list[Box] = []
    for _ in range(n):
        best: Box | None = None
        for _attempt in range(200):
            bx = float(rng.uniform(0, max(width - w, 1.0)))
            by = float(rng.uniform(0, max(height - h, 1.0)))
            best = (bx, by, w, h)
            clear = bx + w < keep_out[0] or bx > keep_out[2] or by + h < keep_out[1] or by > keep_out[3]
            if clear:
                break
        if best is None:  # pragma: no cover - the loop always runs
            raise ExperimentError("could not place a background box")
        boxes.append(best)
    return boxes


@dataclass
class UpdateClock:
    """Sums the time spent in `update()` of the trackers it wraps (mean, not median: dropping is bimodal)."""

    seconds: float = 0.0
    frames: int = 0
    dropped: int = 0


class TimedTracker:
    """Times `update()` of the wrapped tracker into an `UpdateClock` and counts dropped frames."""

    def __init__(self, tracker: Any, clock: UpdateClock) -> None:
        self.inner = tracker
        self.name = tracker.name
        self.clock = clock

    @property
    def last_timings(self) -> dict[str, float]:
        timings: dict[str, float] = self.inner.last_timings
        return timings

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.inner.init(frame, box)

    def update(self, frame: np.ndarray) -> TrackResult:
        t0 = time.perf_counter()
        result: TrackResult = self.inner.update(frame)
        self.clock.seconds += time.perf_counter() - t0
        self.clock.frames += 1
        if self.inner.last_timings.get("dropped", 0.0) == 1.0:
            self.clock.dropped += 1
        return result


# ----------------------------------------------------------------------------------- experiments
#: --tracker names: the pi runtime's (a model stem, Bobby2Params) and the paper's on SiamFC (tracker/paper/)
TRACKER_CHOICES = (*PI_NAMES, *PAPER_NAMES)
#: settings with flags of their own (--model, --threads, --xi; --etas for dropping), never --set
RESERVED = ("model", "threads", "xi", "eta")


@dataclass(frozen=True)
class ExperimentSetup:
    """What to run the experiments on: a tracker name (with a model stem for the pi runtime) and base parameters.

    For the pi names `model` is the stem and `overrides` are Bobby2Params fields; for the paper names
    (`PAPER_NAMES`) `model` is unused and `overrides` are bobby2-paper ``--set`` names
    (tracker/paper/params.py OVERRIDE_NAMES), the tracker built as the registry builds it.
    """

    model: Path | None
    name: str
    threads: int = 1
    xi: int = 10
    max_frames: int | None = None
    progress: bool = True
    overrides: dict[str, Any] = field(default_factory=dict)  # --set (see above)

    @property
    def paper(self) -> bool:
        return self.name in PAPER_NAMES

    def paper_params(self, **overrides: Any) -> Any:
        """The PaperParams a paper-name tracker runs with: the name's own, --set, ξ, then `overrides`."""
        from tracker.paper import paper_params

        return paper_params(self.name, {**self.overrides, "xi": self.xi, **overrides})

    def tracker(self, **overrides: Any) -> Any:
        """A fresh tracker; `overrides` (e.g. ``eta=3``) on top of the setup's (same names for both kinds)."""
        if self.paper:
            from tracker.paper import build_paper

            return build_paper(self.name, threads=self.threads, params=self.paper_params(**overrides))
        from tracker.bobby2 import Bobby2Params, Bobby2Tracker

        if self.model is None:
            raise ExperimentError(f"{self.name}: no model stem given")
        base = Bobby2Params(model=self.model, threads=self.threads, xi=self.xi, **self.overrides)
        return Bobby2Tracker(dataclasses.replace(base, **overrides), name=self.name)


def parse_overrides(items: list[str], tracker: str = "bobby2") -> dict[str, Any]:
    """``--set key=value`` -> overrides for `tracker`: Bobby2Params fields for the pi names, bobby2-paper's
    ``--set`` names for the paper names (model, threads, xi and eta have their own flags)."""
    if tracker in PAPER_NAMES:
        from tracker.paper.params import PaperParamsError
        from tracker.paper.params import parse_overrides as parse_paper

        try:
            return parse_paper(items, reserved=RESERVED)
        except PaperParamsError as exc:
            raise ExperimentError(str(exc)) from exc
    from tracker.bobby2 import Bobby2ParamsError
    from tracker.bobby2.params import parse_overrides as parse

    try:
        return parse(items, reserved=RESERVED)
    except Bobby2ParamsError as exc:
        raise ExperimentError(str(exc)) from exc


def sr_at(curve: list[float | None], threshold: float) -> float | None:
    """SR at `threshold` read off evaluate()'s 101-point success curve (IoU strictly above it)."""
    from tracker.metrics import THRESHOLDS

    i = int(np.argmin(np.abs(THRESHOLDS - threshold)))
    v = curve[i]
    return None if v is None else float(v)


def run_distractors(
    setup: ExperimentSetup, sequences: list[Sequence], percents: tuple[int, ...] = DISTRACTOR_PERCENTS
) -> list[dict[str, Any]]:
    """One row per distractor percentage: SR at 0.25/0.50/0.75/0.90, AO, and the slots replaced."""
    from tqdm import tqdm

    from tracker.evaluation import evaluate

    beta = exemplar_slots(setup.tracker()).active_slots
    rows = []
    for pct in tqdm(percents, desc="distractors", unit="setting", disable=not setup.progress):
        n = int(round(pct / 100.0 * beta))
        if not 0 <= n < beta:
            raise ExperimentError(f"{pct} % of a {beta}-slot buffer leaves no slot for the init exemplar")
        seeds = iter(range(10_000))

        def factory(n: int = n, seeds: Any = seeds) -> DistractorBufferTracker:
            return DistractorBufferTracker(setup.tracker(), n, seed=next(seeds))

        res = evaluate(factory, sequences, name=f"{pct}%", max_frames=setup.max_frames, progress=setup.progress)
        row = {"distractor_pct": pct, "distractor_slots": n, "beta": beta, "AO": res["AO"]}
        for t in SR_THRESHOLDS:
            row[f"SR{int(round(t * 100)):02d}"] = sr_at(res["curve"], t)
        row["TPR"] = res.get("TPR")
        row["sequences"] = {k: {"AO": v["AO"], "SR50": v["SR50"]} for k, v in res["sequences"].items()}
        rows.append(row)
    return rows


def run_dropping(
    setup: ExperimentSetup, sequences: list[Sequence], etas: tuple[int | None, ...] = ETAS
) -> list[dict[str, Any]]:
    """One row per η: AO, SR50, dropped share, mean ms per update, measured and formula speed-up."""
    from tqdm import tqdm

    from tracker.evaluation import evaluate

    rows: list[dict[str, Any]] = []
    base_ms: float | None = None
    for eta in tqdm(etas, desc="dropping", unit="setting", disable=not setup.progress):
        clock = UpdateClock()

        def factory(eta: int | None = eta, clock: UpdateClock = clock) -> TimedTracker:
            return TimedTracker(setup.tracker(eta=eta), clock)

        label = "off" if not eta else str(eta)
        res = evaluate(factory, sequences, name=f"eta={label}", max_frames=setup.max_frames, progress=setup.progress)
        ms = clock.seconds / max(clock.frames, 1) * 1e3
        if not eta:
            base_ms = ms
        rows.append(
            {
                "eta": eta,
                "AO": res["AO"],
                "SR50": res["SR50"],
                "SR75": res["SR75"],
                "dropped_share": clock.dropped / max(clock.frames, 1),
                "ms_per_update_mean": ms,
                "speedup_measured": (base_ms / ms) if (base_ms is not None and ms > 0) else None,
                "speedup_formula": (eta / (eta - 1)) if eta else 1.0,
                "frames": clock.frames,
            }
        )
    if base_ms is None:
        for row in rows:
            row["speedup_measured"] = None
    return rows


# ----------------------------------------------------------------------------------- tables
def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def markdown_table(headers: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "| " + " | ".join("---" for _ in headers) + " |"]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def distractor_table(rows: list[dict[str, Any]]) -> str:
    return markdown_table(
        ["% distractor", "slots", "SR@0.25", "SR@0.50", "SR@0.75", "SR@0.90", "AO"],
        [[r["distractor_pct"], r["distractor_slots"], r["SR25"], r["SR50"], r["SR75"], r["SR90"], r["AO"]] for r in rows],
    )


def dropping_table(rows: list[dict[str, Any]]) -> str:
    return markdown_table(
        ["eta", "AO", "SR50", "SR75", "dropped", "ms/update", "speed-up", "eta/(eta-1)"],
        [
            [
                r["eta"] or "off",
                r["AO"],
                r["SR50"],
                r["SR75"],
                r["dropped_share"],
                r["ms_per_update_mean"],
                r["speedup_measured"],
                r["speedup_formula"],
            ]
            for r in rows
        ],
    )


# ----------------------------------------------------------------------------------- CLI
def _percents(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from exc
    if not vals or any(not 0 <= v < 100 for v in vals):
        raise argparse.ArgumentTypeError(f"percentages must be in 0..99, got {text!r}")
    return vals


def _etas(text: str) -> tuple[int | None, ...]:
    out: list[int | None] = []
    for v in (s.strip() for s in text.split(",")):
        if not v:
            continue
        if v.lower() in ("off", "none", "0"):
            out.append(None)
            continue
        try:
            eta = int(v)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"eta must be 'off' or an integer >= 2, got {v!r}") from exc
        if eta < 2:
            raise argparse.ArgumentTypeError(f"eta must be 'off' or an integer >= 2, got {v!r}")
        out.append(eta)
    if not out:
        raise argparse.ArgumentTypeError("no eta given")
    return tuple(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tracker.datasets import default_help
    from tracker.evaluation import positive_int

    sub = parser.add_subparsers(dest="experiment", required=True, metavar="{distractors,dropping}")
    specs: list[tuple[str, str, Callable[[argparse.ArgumentParser], object]]] = [
        (
            "distractors",
            "buffer slots replaced by background patches: SR at 0.25/0.50/0.75/0.90",
            lambda p: p.add_argument(
                "--percents", type=_percents, default=DISTRACTOR_PERCENTS, help="distractor percentages (default 0,25,50,75)"
            ),
        ),
        (
            "dropping",
            "every eta-th frame dropped: AO, SR50, measured speed-up vs eta/(eta-1)",
            lambda p: p.add_argument("--etas", type=_etas, default=ETAS, help="eta values (default off,10,5,3,2)"),
        ),
    ]
    for name, help_text, extra in specs:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--dataset", type=Path, metavar="DIR",
                       help=f"GOT-10k, OTB, UAV123 or LaSOT folder ({default_help()})")
        p.add_argument(
            "--sequences", help="comma-separated sequence names (default: the validation videos present, else all)"
        )
        p.add_argument("--report", type=Path, required=True, help="write the JSON report here")
        p.add_argument(
            "--tracker",
            default="bobby2",
            choices=TRACKER_CHOICES,
            help="shipped tracker: the pi runtime (bobby2, bobby2-int8) or the paper's on SiamFC (bobby2-paper, "
            "bobby2-paper-fd30)",
        )
        p.add_argument(
            "--model", type=Path, help="pi runtime only: model stem to use instead of the shipped one (<stem>.track.onnx ...)"
        )
        p.add_argument("--threads", type=positive_int, default=1, help="onnxruntime threads (default 1)")
        p.add_argument("--xi", type=int, default=10, help="buffer refresh interval (default 10; 0 = never)")
        p.add_argument("--max-frames", type=positive_int, help="use only the first N frames of each sequence")
        p.add_argument("--markdown", type=Path, help="also write the table as Markdown here")
        p.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override a tracker setting, e.g. --set presence_threshold=0.4 (repeatable; the names "
            "`tu3-follow eval --set` takes for bobby2, or beta_max, anchor_slots, presence_threshold, "
            "refresh_obj_threshold, hold_when_absent for bobby2-paper(-fd30))",
        )
        p.add_argument("--no-progress", action="store_true", help="no progress bars")
        extra(p)


def _default_sequences(root: Path) -> list[str] | None:
    from tracker.datasets import got10k_names, split_of
    from tracker.training.split import VALIDATION_VIDEOS

    try:
        names = got10k_names(root)
        # The project's split by name, or a clip's own meta_info.ini "split: validation" (the rendered set).
        val = [n for n in names if n in VALIDATION_VIDEOS or split_of(root / n) == "validation"]
    except (DatasetError, OSError):
        return None
    return val or None


def _own_settings(tracker: str, custom_model: bool) -> dict[str, Any]:
    from tracker.bobby2.params import variant_defaults

    if custom_model:
        return {}
    return {k: v for k, v in variant_defaults(tracker).items() if k != "xi"}


def _setup(args: argparse.Namespace) -> ExperimentSetup:
    """The command line's ExperimentSetup; ExperimentError for an option the chosen tracker cannot take."""
    common: dict[str, Any] = {
        "threads": args.threads,
        "xi": args.xi,
        "max_frames": args.max_frames,
        "progress": not args.no_progress,
    }
    if args.tracker in PAPER_NAMES:
        if args.model:
            raise ExperimentError(
                f"--model is for the pi runtime ({', '.join(PI_NAMES)}); {args.tracker} runs SiamFC's nets "
                "from ../shared/peers/siamfc (tune it with --set)"
            )
        return ExperimentSetup(model=None, name=args.tracker, overrides=parse_overrides(args.set, args.tracker), **common)
    from tracker.bobby2 import model_stem

    stem = args.model if args.model else model_stem(args.tracker)
    return ExperimentSetup(
        model=stem,
        name=args.tracker if not args.model else Path(args.model).name,
        # the tracker's own run-time settings, except ξ: --xi sets it
        overrides={**_own_settings(args.tracker, bool(args.model)), **parse_overrides(args.set, args.tracker)},
        **common,
    )


def run(args: argparse.Namespace) -> int:
    try:
        setup = _setup(args)
        if args.dataset is None:
            args.dataset = default_dataset()
        names = [s.strip() for s in args.sequences.split(",") if s.strip()] if args.sequences else _default_sequences(args.dataset)
        sequences = open_dataset(args.dataset, names)
        probe = setup.tracker()  # fail early on a missing or broken model (or a setting out of range)
        if args.experiment == "distractors":
            rows = run_distractors(setup, sequences, args.percents)
            table = distractor_table(rows)
        else:
            rows = run_dropping(setup, sequences, args.etas)
            table = dropping_table(rows)
    except (DatasetError, TrackerUnavailable, TrackerError, ExperimentError) as exc:
        print(f"experiment {args.experiment}: {exc}", file=sys.stderr)
        return 2
    config: dict[str, Any] = {"threads": args.threads, "xi": args.xi, "max_frames": args.max_frames, "set": setup.overrides}
    if setup.paper:
        model = f"{setup.name} ({probe.paper.backbone})"
        # what the rows ran with (eta per row in dropping), so a row's label is checkable
        config["paper_params"] = {k: v for k, v in dataclasses.asdict(probe.paper).items() if k != "siamfc"}
    else:
        model = str(setup.model)
    report = {
        "experiment": args.experiment,
        "tracker": args.tracker,
        "model": model,
        "dataset": str(Path(args.dataset).resolve()),
        "sequences": [s.name for s in sequences],
        "config": config,
        "rows": rows,
    }
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text(json.dumps(report, indent=2, default=str) + "\n", encoding="utf-8")
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(table + "\n", encoding="utf-8")
    label = model if setup.paper else Path(model).name
    print(f"{args.experiment} on {', '.join(s.name for s in sequences)} (model {label}):")
    print(table)
    return 0
