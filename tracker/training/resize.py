"""Re-export a shipped BOBBY2 `pi` model at another search-crop size, with the same weights.

The pi graph is NanoTrack v2's frozen backbone and head (the public checkpoint, never trained here:
`TrainConfig.head_lr_scale = 0`) plus BOBBY2's own small parts (objectness head; the mean fusion has
no weights). Everything but the crop size is fully convolutional or pooled, so the same weights run at
any search size; only the exported graphs fix it. This rebuilds the torch model at `search_size` from
NanoTrack's checkpoint and the ONNX file's own initializers (named after the state dict), checks that
every BOBBY2 weight was found, and exports it: `--search-size 255` is NanoTrack's own geometry, which
the containment test (tests/test_bobby2_contains_nano.py) and the 191-vs-255 choice need.

    python -m tracker.training.resize --model tracker/models/bobby2_pi --search-size 255 --out runs/b255/bobby2_pi
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from tracker.model_io import ModelSpec, model_paths, read_metadata
from tracker.training import TrainingError


class ResizeError(Exception):
    """The model cannot be rebuilt at another size; the message says which file or weight."""


def _nanotrack_checkpoint() -> Path:
    from tracker.registry import default_nano_dir

    return default_nano_dir() / "pytorch" / "nanotrackv2.pth"


def resize_model(stem: Path, search_size: int, out: Path, nanotrack: Path | None = None, beta: int | None = None) -> ModelSpec:
    """Write `<out>.exemplar.onnx` / `<out>.track.onnx`: the model at `stem` with a `search_size` crop
    (and `beta` buffer slots, default the model's). Returns the new spec."""
    import onnx
    import torch
    from onnx import numpy_helper

    from tracker.training.backbone import load_nanotrack_state, read_nanotrack_checkpoint
    from tracker.training.export import export_fp32, track_macs
    from tracker.training.models import PI, Bobby2Pi

    _, track_path = model_paths(stem)
    if not track_path.is_file():
        raise ResizeError(f"{track_path} is missing")
    proto = onnx.load(str(track_path))  # once: the spec and the weights both come from it
    spec = read_metadata(proto)
    if spec is None:
        raise ResizeError(f"{track_path}: no BOBBY2 metadata; not a model of this project")
    if spec.variant != "pi" or spec.quantized:
        raise ResizeError(f"{track_path}: only fp32 pi models can be resized (variant {spec.variant}, quantized {spec.quantized})")
    if search_size < spec.exemplar_size or (search_size - spec.exemplar_size) % spec.stride:
        raise ResizeError(f"--search-size {search_size}: must be {spec.exemplar_size} + a multiple of {spec.stride}")
    box_from = str(spec.extra.get("box_from", "fused"))
    config = dataclasses.replace(
        PI, search_size=search_size, beta=beta or spec.beta, fusion="mean", context_amount=spec.context_amount,
        box_from="first" if box_from == "first" else "fused",
    )
    model = Bobby2Pi(config).eval()
    load_nanotrack_state(model.backbone, model.head, read_nanotrack_checkpoint(nanotrack or _nanotrack_checkpoint()))
    weights = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    # NanoTrack's parts come from its checkpoint; the mean fusion's modules hold unused weights.
    own = {k: v for k, v in model.state_dict().items() if not k.startswith(("backbone.", "head.", "fusion"))}
    missing = [k for k in own if f"model.{k}" not in weights]
    if missing:
        raise ResizeError(f"{track_path}: weights {missing[:3]} not found (exported with a learned fusion?)")
    with torch.no_grad():
        for k, t in own.items():
            src = torch.from_numpy(weights[f"model.{k}"].copy())
            if tuple(src.shape) != tuple(t.shape):
                raise ResizeError(f"{track_path}: weight {k} has shape {tuple(src.shape)}, expected {tuple(t.shape)}")
            t.copy_(src)
    extra = {**spec.extra, "resized_from": str(stem), "created_by": "python -m tracker.training.resize",
             "macs_track": track_macs(model)}
    _, _, new = export_fp32(model, out, extra)
    return new


def write_wide(stem: Path, search_size: int = 255, calib: Path | None = None) -> list[Path]:
    """The wide-look graph of `stem` (``<stem>.wide.onnx``: its track graph at `search_size`, the
    runtime's `Bobby2Params.wide_look`) and, with `calib` (a GOT-10k folder of training clips), its
    int8 copy ``<stem>-int8.wide.onnx`` quantised as `export --int8` quantises (quantize.py's recipe
    and stored keep-float list). Returns the files written."""
    import shutil
    import tempfile

    from tracker.model_io import wide_path
    from tracker.training.quantize import int8_stem, quantize_model

    written = []
    with tempfile.TemporaryDirectory(prefix="tu3-wide-") as tmp:
        work = Path(tmp) / stem.name
        spec = resize_model(stem, search_size, work)
        shutil.copyfile(model_paths(work)[1], wide_path(stem))
        written.append(wide_path(stem))
        if calib is not None:
            quantize_model(None, work, calib, spec, progress=False)
            shutil.copyfile(model_paths(int8_stem(work))[1], wide_path(int8_stem(stem)))
            written.append(wide_path(int8_stem(stem)))
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tracker.training.resize",
        description="Re-export a BOBBY2 pi model at another search-crop size (same weights). "
        "Example: --model tracker/models/bobby2_pi --search-size 255 --out runs/b255/bobby2_pi; "
        "--wide writes the runtime's wide-look graph beside the model instead: "
        "--model tracker/models/bobby2_pi --wide --calib ../shared/data/sot (also its int8 copy)",
    )
    parser.add_argument("--model", type=Path, required=True, help="model stem (files <stem>.exemplar.onnx, <stem>.track.onnx)")
    parser.add_argument("--search-size", type=int, help="search crop side in pixels, e.g. 255 (NanoTrack's; the default with --wide)")
    parser.add_argument("--beta", type=int, help="buffer slots (default: the model's)")
    parser.add_argument("--out", type=Path, help="output stem (not with --wide)")
    parser.add_argument("--wide", action="store_true", help="write <model>.wide.onnx, the track graph at --search-size")
    parser.add_argument("--calib", type=Path, help="with --wide: also write <model>-int8.wide.onnx, calibrated on this GOT-10k folder")
    args = parser.parse_args(argv)
    if args.wide == (args.out is not None):
        print("resize: give either --out STEM or --wide", file=sys.stderr)
        return 2
    if args.calib is not None and not args.wide:
        print("resize: --calib goes with --wide", file=sys.stderr)
        return 2
    size = args.search_size or (255 if args.wide else None)
    if size is None:
        print("resize: --search-size is required with --out (e.g. 255)", file=sys.stderr)
        return 2
    try:
        if args.wide:
            for path in write_wide(args.model, size, args.calib):
                print(f"wrote {path}")
            from tracker.bobby2.selfcheck import SelfCheckError, add_wide_reference, reference_path

            if reference_path(args.model).is_file():
                try:
                    print(f"self-check reference: {add_wide_reference(args.model)} (with the wide graph's outputs)")
                except SelfCheckError as exc:
                    print(f"resize: {exc}", file=sys.stderr)
                    return 2
            return 0
        spec = resize_model(args.model, size, args.out, beta=args.beta)
    except (ResizeError, TrainingError, OSError) as exc:  # TrainingError: NanoTrack's checkpoint missing or unreadable
        print(f"resize: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} (search {spec.search_size} px, score map {spec.score_size}, beta {spec.beta})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
