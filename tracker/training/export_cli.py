"""`tu3-follow export`: a training checkpoint (or the best snapshot of a run, select.py) -> the two BOBBY2
ONNX graphs (export.py), the model self-check's fp32 reference outputs (tracker/bobby2/selfcheck.py), and
with ``--int8`` their static QDQ int8 versions (quantize.py), self-checked on this CPU. ``--from-onnx``
keeps the fp32 graphs already at ``--out`` and redoes the rest (a new int8 recipe on a shipped model).

torch is imported inside run() and the helpers, never at module import.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from tracker.model_io import ModelSpec, model_paths
from tracker.training.export import ExportError, export_fp32, provenance

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", type=Path, help="training checkpoint (runs/pi191/step001215.pt)")
    which.add_argument(
        "--select-from",
        type=Path,
        help="a run folder of step<N>.pt snapshots: export the one with the best VOT-LT F on --valset "
        "(the scores go to <run>/selection.json)",
    )
    which.add_argument(
        "--from-onnx",
        action="store_true",
        help="no checkpoint: keep the fp32 graphs already at --out and redo what is made from them "
        "(the self-check reference, and with --int8 the int8 graphs)",
    )
    parser.add_argument("--valset", type=Path, help="with --select-from: a GOT-10k folder with absent frames (make valset)")
    parser.add_argument("--out", type=Path, required=True, help="model stem, e.g. tracker/models/bobby2_pi")
    parser.add_argument("--int8", action="store_true", help="also write static QDQ int8 graphs")
    parser.add_argument("--calib", type=Path, default=None, help="GOT-10k root for int8 calibration crops")
    parser.add_argument("--calib-samples", type=int, default=64, help="calibration crops per graph")
    parser.add_argument("--no-fp32", action="store_true", help="write only the int8 graphs (they need fp32 first)")
    parser.add_argument(
        "--box-from",
        choices=("fused", "first"),
        default=None,
        help="pi: the correlation map the box tower reads: the fused buffer (fused) or slot 0, the "
        "operator's exemplar (first); default: as trained (no trained weight depends on it)",
    )


def run(args: argparse.Namespace) -> int:
    from tracker.training import TrainingError
    from tracker.training.train import model_from_checkpoint

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides: dict[str, Any] = {} if getattr(args, "box_from", None) is None else {"box_from": args.box_from}
    try:
        if args.from_onnx:
            return _from_onnx(args)
        checkpoint = args.checkpoint
        if checkpoint is None:
            from tracker.training.select import select_checkpoint

            if args.valset is None:
                raise ExportError("--select-from needs --valset <folder with absent frames> (make valset)")
            checkpoint = select_checkpoint(args.select_from, args.valset, model_overrides=overrides)
            print(f"selected: {checkpoint} (scores in {args.select_from / 'selection.json'})")
        model, blob = model_from_checkpoint(checkpoint, **overrides)
        extra = provenance(blob, checkpoint, model)
        ex_path, tr_path, spec = export_fp32(model, args.out, extra)
        print(f"fp32: {ex_path} {tr_path}")
        _derived(args, spec)
        if args.no_fp32:
            ex_path.unlink()
            tr_path.unlink()
    except (TrainingError, ExportError) as exc:
        log.error("%s", exc)
        return 2
    print(json.dumps({k: v for k, v in extra.items() if k != "val_videos"}, default=str))
    return 0


def _derived(args: argparse.Namespace, spec: ModelSpec) -> None:
    """What is made from the fp32 graphs at args.out: the self-check reference, then the int8 graphs."""
    from tracker.bobby2.selfcheck import SelfCheckError, check_model, write_reference

    if args.int8 and args.calib is None:
        raise ExportError("--int8 needs --calib <GOT-10k root> (real crops; never dynamic quantisation)")
    try:
        print(f"self-check reference: {write_reference(args.out)}")
    except SelfCheckError as exc:
        raise ExportError(str(exc)) from exc
    if not args.int8:
        return
    from tracker.training.quantize import int8_stem, quantize_model

    q_ex, q_tr = quantize_model(None, args.out, args.calib, spec, args.calib_samples)
    print(f"int8: {q_ex} {q_tr}")
    try:
        verdict = check_model(int8_stem(args.out))
    except SelfCheckError as exc:
        raise ExportError(str(exc)) from exc
    print(f"on this CPU: {verdict.summary()}")
    if not verdict.ok:
        log.warning("the int8 graphs fail the self-check on this CPU: %s", verdict.reason)


def _from_onnx(args: argparse.Namespace) -> int:
    """`--from-onnx`: the fp32 graphs at --out stay; the self-check reference (and int8) are made again."""
    from tracker.model_io import METADATA_KEY, read_metadata
    from tracker.training import TrainingError

    _, tr_path = model_paths(args.out)
    try:
        if not tr_path.is_file():
            raise ExportError(f"--from-onnx: {tr_path} is missing (export the fp32 graphs with --checkpoint first)")
        spec = read_metadata(tr_path)
        if spec is None:
            raise ExportError(f"--from-onnx: {tr_path} has no metadata_props[{METADATA_KEY!r}]; export it again")
        _derived(args, spec)
    except (TrainingError, ExportError) as exc:
        log.error("%s", exc)
        return 2
    return 0
