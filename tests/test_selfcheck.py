"""The model self-check (tracker/bobby2/selfcheck.py, app/model_check.py) on the shipped graphs and on
deliberately damaged copies of them: a corrupted int8 scale falls back to fp32, a damaged fp32 graph
makes the service refuse to follow, with the reason in a STATUSTEXT (real MAVLink) and on zenoh status
(a real session on loopback)."""

from __future__ import annotations

import json
import queue
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import onnx
import pytest
from conftest import shared_path
from loopback import free_port
from onnx import numpy_helper
from test_safety import make_rig

from app.cli import main
from app.config import AppConfig, ZenohConfig
from app.model_check import checked_tracker
from app.service import FollowService
from drivers.vehicle import TrackCommand, TrackCommandKind
from tracker.bobby2 import MODELS_DIR
from tracker.bobby2.selfcheck import (
    INT8_TOLERANCE,
    SelfCheckError,
    add_wide_reference,
    check_model,
    reference_path,
    write_reference,
)

STEM = MODELS_DIR / "bobby2_pi"
INT8 = MODELS_DIR / "bobby2_pi-int8"
WAIT = 30.0  # real seconds, an upper bound for zenoh delivery


def _scale(path: Path, name: str, factor: float) -> None:
    """Multiply the initializer `name` of the ONNX file at `path` by `factor`, in place."""
    model = onnx.load(str(path))
    init = next(i for i in model.graph.initializer if i.name == name)
    arr = numpy_helper.to_array(init)
    init.CopyFrom(numpy_helper.from_array((arr * factor).astype(arr.dtype), name))
    onnx.save(model, str(path))


@pytest.fixture
def models(tmp_path: Path) -> Path:
    """A copy of the shipped export (fp32, int8, self-check reference) in tmp_path; returns its fp32 stem."""
    for f in MODELS_DIR.glob("bobby2_pi*"):
        shutil.copy(f, tmp_path / f.name)
    return tmp_path / "bobby2_pi"


def corrupt_int8(stem: Path) -> None:
    """The box head's output scale quartered: its QuantizeLinear clips the box branch (a bad calibration)."""
    _scale(stem.with_name("bobby2_pi-int8.track.onnx"), "/bbox_pred/bbox_pred.0/Conv_output_0_scale", 0.25)


def corrupt_fp32(stem: Path) -> None:
    """The first convolution's weights x1.5: fp32 that computes something else (as a broken runtime would)."""
    path = stem.with_name("bobby2_pi.track.onnx")
    model = onnx.load(str(path))
    inits = {i.name for i in model.graph.initializer}
    first = next(n.input[1] for n in model.graph.node if n.op_type == "Conv" and n.input[1] in inits)
    _scale(path, first, 1.5)


def test_the_shipped_fp32_and_int8_graphs_pass_on_this_cpu() -> None:
    fp32, int8 = check_model(STEM), check_model(INT8)
    assert fp32.ok and not fp32.quantized and fp32.loc < 1e-4, fp32.summary()
    assert int8.ok and int8.quantized and int8.loc < INT8_TOLERANCE.loc, int8.summary()
    assert reference_path(INT8) == reference_path(STEM) == MODELS_DIR / "bobby2_pi.selfcheck.npz"


def test_a_corrupted_int8_scale_is_caught_and_fp32_runs_instead(models: Path) -> None:
    corrupt_int8(models)
    verdict = check_model(models.with_name("bobby2_pi-int8"))
    assert not verdict.ok and "box branch" in verdict.reason and verdict.loc > 0.5
    cfg = AppConfig().with_value("tracker.name", "bobby2-int8").with_value("tracker.model", str(models) + "-int8")
    checked = checked_tracker(cfg)
    assert checked.refusal is None
    assert checked.tracker.name == "bobby2" and Path(checked.tracker.params.model) == models
    assert "int8 is off on this CPU" in checked.notes[0] and "fp32 self-check ok" in checked.notes[1]


def test_a_corrupted_int8_wide_graph_is_caught_by_name(models: Path) -> None:
    """The wide-look graph is checked too (against the fp32 wide graph's stored outputs): the same
    damage in it alone turns int8 off, and the reason names the wide graph."""
    _scale(models.with_name("bobby2_pi-int8.wide.onnx"), "/bbox_pred/bbox_pred.0/Conv_output_0_scale", 0.25)
    verdict = check_model(models.with_name("bobby2_pi-int8"))
    assert not verdict.ok and "wide graph: box branch" in verdict.reason and verdict.loc > 0.5, verdict.reason
    assert "wide graph" not in check_model(INT8).reason  # the shipped one passes


def test_a_damaged_fp32_wide_graph_is_refused_by_name(models: Path) -> None:
    """The fp32 wide graph is held to its stored outputs like the track graph: a runtime that computes
    something else there is refused before it follows."""
    path = models.with_name("bobby2_pi.wide.onnx")
    model = onnx.load(str(path))
    inits = {i.name for i in model.graph.initializer}
    first = next(n.input[1] for n in model.graph.node if n.op_type == "Conv" and n.input[1] in inits)
    _scale(path, first, 1.5)
    verdict = check_model(models)
    assert not verdict.ok and "wide graph:" in verdict.reason, verdict.reason
    checked = checked_tracker(AppConfig().with_value("tracker.model", str(models)))
    assert checked.refusal is not None and "wide graph" in checked.refusal


def test_a_reference_without_the_wide_outputs_still_checks_int8_wide_live(models: Path) -> None:
    """An export whose reference predates the wide keys: int8's wide graph is judged against the fp32
    wide graph run here, as before; `add_wide_reference` then adds the keys and leaves the rest as it was."""
    ref = dict(np.load(reference_path(models)))
    old = {k: v for k, v in ref.items() if not k.startswith("wide_")}
    assert len(old) < len(ref)  # the shipped reference has them
    np.savez_compressed(reference_path(models), **old)
    assert check_model(models.with_name("bobby2_pi-int8")).ok
    _scale(models.with_name("bobby2_pi-int8.wide.onnx"), "/bbox_pred/bbox_pred.0/Conv_output_0_scale", 0.25)
    assert "wide graph: box branch" in check_model(models.with_name("bobby2_pi-int8")).reason
    add_wide_reference(models)
    again = dict(np.load(reference_path(models)))
    assert sorted(again) == sorted(ref)
    for key, value in old.items():
        np.testing.assert_array_equal(again[key], value)
    for key in ("wide_obj", "wide_cls", "wide_loc"):
        np.testing.assert_allclose(again[key], ref[key], rtol=1e-4, atol=1e-5)


def test_damaged_fp32_is_refused_and_a_missing_reference_too(models: Path) -> None:
    corrupt_fp32(models)
    checked = checked_tracker(AppConfig().with_value("tracker.model", str(models)))
    assert checked.refusal is not None and "model self-check failed: fp32 self-check OFF" in checked.refusal
    reference_path(models).unlink()
    with pytest.raises(SelfCheckError, match="selfcheck.npz"):
        check_model(models)
    checked = checked_tracker(AppConfig().with_value("tracker.model", str(models)))
    assert checked.refusal is not None and "could not run" in checked.refusal


def test_the_reference_is_remade_from_the_graphs(models: Path) -> None:
    before = dict(np.load(reference_path(models)))
    reference_path(models).unlink()
    write_reference(models)
    after = dict(np.load(reference_path(models)))
    assert sorted(before) == sorted(after)
    for key in ("obj", "cls", "loc", "wide_obj", "wide_cls", "wide_loc"):
        np.testing.assert_allclose(after[key], before[key], rtol=1e-4, atol=1e-5)


def test_doctor_says_int8_is_off_and_fails_on_damaged_fp32(models: Path, capsys: pytest.CaptureFixture[str]) -> None:
    corrupt_int8(models)
    argv = ["doctor", "--skip", "camera", "--skip", "link", "--skip", "zenoh", "--tracker", "bobby2-int8"]
    cfg = models.parent / "c.toml"
    cfg.write_text(f'[tracker]\nmodel = "{models}-int8"\n')
    assert main([*argv, "--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "OK   selfchk int8 is off on this CPU" in out and "OK   model   bobby2:" in out
    corrupt_fp32(models)
    assert main([*argv, "--config", str(cfg)]) == 1
    assert "FAIL selfchk model self-check failed: fp32 self-check OFF" in capsys.readouterr().out


@pytest.fixture
def refusing(models: Path) -> Iterator[tuple[object, FollowService, str]]:
    """The service started on a damaged fp32 model, telemetry on a loopback zenoh endpoint."""
    from app.telemetry import open_session, zenoh_config

    corrupt_fp32(models)
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = (AppConfig().with_value("tracker.model", str(models)).with_value("machine.zenoh", {"listen": [ep]})
           .with_value("telemetry.status_hz", 20.0).with_value("telemetry.preview_hz", 0.0))
    for rig in make_rig(cfg):
        service = FollowService(cfg, rig.clock, None, source=rig.source, link=rig.link)
        service.start(run_pipeline=False)
        gcs = open_session(zenoh_config(ZenohConfig(listen=(), connect=(ep,))), "test gcs")
        try:
            yield rig, service, gcs
        finally:
            gcs.close()
            service.stop()


def test_the_service_refuses_to_follow_a_damaged_model_and_says_why(refusing: tuple[object, FollowService, object]) -> None:
    rig, service, gcs = refusing
    status: queue.Queue[bytes] = queue.Queue()
    sub = gcs.declare_subscriber(f"tu3/{service.config.machine.vehicle_id}/status",  # type: ignore[attr-defined]
                                 lambda s: status.put(s.payload.to_bytes()))
    text = rig.copter.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "refusing" in m.text)  # type: ignore[attr-defined]
    assert text.text.startswith("TU3 refusing to follow: model self-check failed")
    service.pipeline.step()
    ok, why = service.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, 0.4, 0.4, 0.6, 0.6))
    assert not ok and "model self-check failed" in why
    deadline = time.monotonic() + WAIT
    while True:
        msg = json.loads(status.get(timeout=max(0.01, deadline - time.monotonic())))
        if msg.get("reason") and "model self-check failed" in msg["reason"]:
            break
    assert msg["state"] == "IDLE"
    for _ in range(3):
        service.pipeline.step()
    assert service.pipeline.state.value == "IDLE" and not rig.copter.setpoints()  # type: ignore[attr-defined]
    sub.undeclare()


def test_resize_wide_stores_the_wide_graphs_reference(models: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`python -m tracker.training.resize --wide` rewrites the wide graph and adds its outputs to the
    export's reference, so the next self-check holds the new graph to them."""
    from tracker.training.resize import main as resize_main

    shared_path("peers", "nanotrack", "v2", "pytorch", "nanotrackv2.pth")  # resize rebuilds from NanoTrack's weights
    ref = dict(np.load(reference_path(models)))
    np.savez_compressed(reference_path(models), **{k: v for k, v in ref.items() if not k.startswith("wide_")})
    assert resize_main(["--model", str(models), "--wide"]) == 0
    assert "with the wide graph's outputs" in capsys.readouterr().out
    again = dict(np.load(reference_path(models)))
    np.testing.assert_allclose(again["wide_loc"], ref["wide_loc"], rtol=1e-4, atol=1e-5)
    assert check_model(models).ok


def test_resize_without_nanotracks_weights_says_so_in_one_line(
    models: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from tracker.training.resize import main as resize_main

    monkeypatch.setenv("TU3_NANOTRACK_DIR", str(tmp_path / "no-nanotrack"))
    assert resize_main(["--model", str(models), "--wide"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("resize:") and "nanotrackv2.pth" in err[0]
