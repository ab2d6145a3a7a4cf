"""Choosing a training snapshot by the runtime's VOT-LT F on a set with absent frames (tracker/training/select.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from app.cli import main
from tests.conftest import shared_path
from tracker.testset import build_testset
from tracker.training import TrainingError
from tracker.training.backbone import load_nanotrack_state, read_nanotrack_checkpoint
from tracker.training.models import Bobby2Pi
from tracker.training.select import SnapshotScore, best, select_checkpoint, snapshots
from tracker.training.train import TrainConfig, config_to_dict, save_checkpoint


def _snapshot(run: Path, step: int, objectness_bias: float) -> Path:
    """A real NanoTrack-weights pi model whose objectness always says present (bias > 0) or absent (< 0)."""
    cfg = TrainConfig().with_model(search_size=191, fusion="mean")
    model = Bobby2Pi(cfg.model).eval()
    nano = read_nanotrack_checkpoint(shared_path("peers", "nanotrack", "v2", "pytorch", "nanotrackv2.pth"))
    load_nanotrack_state(model.backbone, model.head, nano)
    last = model.objectness.mlp[-1]
    assert isinstance(last, torch.nn.Linear)
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.constant_(last.bias, objectness_bias)
    path = run / f"step{step:06d}.pt"
    save_checkpoint(path, {"train_config": config_to_dict(cfg), "state_dict": model.state_dict()})
    return path


def test_the_snapshot_that_says_absent_when_the_target_is_gone_is_chosen(tmp_path: Path) -> None:
    sot = shared_path("data", "sot")
    valset = tmp_path / "valset"
    build_testset(sot, valset, ["wakeboard7", "building5"], progress=False)
    run = tmp_path / "run"
    _snapshot(run, 0, 20.0)  # the untrained baseline: never a candidate
    _snapshot(run, 10, -20.0)  # always "absent": credits nothing, F = 0
    always_present = _snapshot(run, 20, 20.0)
    assert [s for s, _ in snapshots(run)] == [0, 10, 20]
    chosen = select_checkpoint(run, valset, progress=False)
    assert chosen == always_present
    report = json.loads((run / "selection.json").read_text())
    by_step = {s["step"]: s for s in report["scores"]}
    assert set(by_step) == {10, 20}
    assert by_step[10]["F"] == 0.0 and by_step[10]["TPR"] == 0.0
    # It tracks; its objectness never says gone, yet the runtime's patch check (tracker/bobby2/patches.py),
    # which does not ask the network, lets go of most of the spliced-in scene (0.81 here, 25 Dec).
    assert by_step[20]["F"] > 0.3 and by_step[20]["TNR"] > 0.5
    # and through the CLI: select, then export the chosen one
    out = tmp_path / "models" / "bobby2_pi"
    argv = ["export", "--select-from", str(run), "--valset", str(valset), "--out", str(out)]
    assert main(argv) == 0
    assert out.with_name("bobby2_pi.track.onnx").is_file()


def test_ties_go_to_the_earlier_step_and_bad_runs_are_clear_errors(tmp_path: Path) -> None:
    a, b = SnapshotScore("a", 300, 0.7, 0.6, 0.9, 1.0), SnapshotScore("b", 100, 0.7, 0.5, 0.9, 1.0)
    assert best([a, b]) is b
    with pytest.raises(TrainingError, match="not found"):
        snapshots(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(TrainingError, match="--keep-snapshots"):
        snapshots(tmp_path / "empty")
    with pytest.raises(TrainingError, match="no snapshot"):
        best([])
    argv = ["export", "--select-from", str(tmp_path / "empty"), "--out", str(tmp_path / "m")]
    assert main(argv) == 2  # no --valset: a one-line error, not a traceback
