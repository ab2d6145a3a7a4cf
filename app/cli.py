"""`tu3-follow`: one console command, one subcommand per job.

Each subcommand lives in the module that owns the job and exposes two functions:
`add_arguments(parser)` and `run(args) -> int`. Modules are imported only to build their parser,
so they must stay import-light (no torch, no sessions opened at import time).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from app.cli_help import HELP, epilog

# OpenCV prints its own "[ WARN:0@...]" lines (e.g. for a missing camera) past Python's logging; the
# errors we raise already say what failed. Set before any module imports cv2.
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

#: name -> (module, one-line help). The order is the order `--help` shows.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("app.service", "run the follow service on the vehicle (camera, tracker, link)"),
    "sim": ("sim_harness.cli", "fly the app against the mock vehicle on footage or a procedural scene"),
    "replay": ("app.replay", "re-run a recorded flight through tracker, smoother and controller"),
    "eval": ("tracker.eval_cli", "score trackers on annotated footage (GOT-10k, OTB, UAV123, LaSOT layouts)"),
    "dataset": ("sim_harness.dataset_cli", "render the project's own tracking clips, or convert a downloaded public set"),
    "testset": ("tracker.testset", "build the held-out BOBBY2 test set (test videos + cut-away copies with absent frames)"),
    "soak": ("sim_harness.soak", "the real run service on footage against the mock vehicle: RSS, latency, setpoints/s (JSON)"),
    "bench": ("app.bench", "per-stage timing of trackers (and the smoother) at 1 and 2 threads"),
    "train": ("tracker.training.cli", "train BOBBY2 (needs the 'train' extra: torch)"),
    "export": ("tracker.training.export_cli", "export a trained BOBBY2 checkpoint to ONNX (fp32 and int8)"),
    "experiment": ("tracker.experiments", "the BOBBY2 paper's experiments (buffer distractors, frame dropping)"),
    "gcs": ("app.gcs", "ground-station commands: follow, stop, set, watch, ui"),
    "doctor": ("app.doctor", "check camera, link and model before a flight"),
}


#: Commands that read tracking data: without ../shared they use the project's rendered set, whose
#: renderer (in sim_harness, above tracker/) this module hands down to tracker.datasets on import.
DATA_COMMANDS = frozenset({"eval", "bench", "train", "experiment"})
RENDERER_MODULE = "sim_harness.dataset_cli"


def quiet_opencv() -> None:
    """Only OpenCV's errors, also when cv2 was imported before this module (tests, an embedding program)."""
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        with contextlib.suppress(AttributeError):  # an OpenCV build without cv2.utils.logging
            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


class OperatorParser(argparse.ArgumentParser):
    """argparse with help pages laid out as written and one-line errors: what is wrong, where to look."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with `argv`, only the module of the subcommand it names is imported.

    `tu3-follow run` on the vehicle must not import what `eval`, `replay` or `train` need (matplotlib,
    scipy and the rest cost the follow service tens of MB of RSS and seconds of start-up), so the other
    subcommands get a parser with their help line only. Without `argv` every module is imported.
    """
    parser = OperatorParser(
        prog="tu3-follow",
        description="TU-3 Follow: see a person or vehicle and follow it with an ArduPilot quadrotor.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = None if argv is None else next((a for a in argv if not a.startswith("-")), "")
    for name, (module_name, help_text) in COMMANDS.items():
        if chosen is not None and name != chosen:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module_name.startswith(exc.name):
                raise
            p = sub.add_parser(name, help=f"{help_text} [not built yet]")
            p.set_defaults(_missing=module_name)
            continue
        description, _ = HELP.get(name, (help_text, ""))
        p = sub.add_parser(name, help=help_text, description=description,
                           epilog=epilog(name) if name in HELP else None)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    quiet_opencv()
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2) if args.verbose else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "_missing", None):
        print(f"tu3-follow {args.command}: {args._missing} is not part of this build yet", file=sys.stderr)
        return 2
    if args.command in DATA_COMMANDS:
        importlib.import_module(RENDERER_MODULE)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
