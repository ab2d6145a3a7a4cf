"""app.replay: a recorded FollowPipeline flight (pymavlink ArduCopter peer, KCF, PNG frames) replays to the
identical setpoints; another tracker or config reports the differences; damaged folders say what was skipped."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import pytest
from test_recorder import RecordedFlight, record_flight

from app.replay import (
    ReplayError,
    add_arguments,
    command_for_box,
    load_flight,
    replay_flight,
    report_for,
    run,
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedFlight:
    f = record_flight(tmp_path_factory.mktemp("replay"), frames=60, tracker="kcf", frame_format="png")
    shutil.copy(f.clip / "groundtruth.txt", f.path / "groundtruth.txt")  # GOT-10k ground truth beside the frames
    return f


def test_replay_gives_identical_setpoints(recorded: RecordedFlight) -> None:
    flight = load_flight(recorded.path)
    run = replay_flight(flight)
    report = report_for(flight, run)
    sp = report["setpoints"]
    assert sp["flight_sends"] >= 10
    assert sp["replay_sends"] == sp["flight_sends"]
    assert sp["differing_steps"] == 0 and sp["first_difference"] is None
    assert sp["max_abs_diff"] and all(v == 0.0 for v in sp["max_abs_diff"].values())
    assert report["states"]["compared"] == len(recorded.records) and report["states"]["mismatches"] == 0
    assert report["transitions"]["replay"] == report["transitions"]["flight"]
    assert report["tracker_vs_flight"]["identical_boxes"] == report["tracker_vs_flight"]["compared"] > 40
    assert report["identical"] is True
    assert report["skipped"] == [] and report["notes"] == []
    gt = report["groundtruth"]
    assert gt["replay"] == gt["flight"] and gt["replay"]["frames"] > 40 and gt["replay"]["ao"] > 0.5


def test_replay_is_deterministic(recorded: RecordedFlight) -> None:
    flight = load_flight(recorded.path)
    a = report_for(flight, replay_flight(flight))
    b = report_for(flight, replay_flight(flight))
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_another_tracker_reports_the_differences(recorded: RecordedFlight) -> None:
    flight = load_flight(recorded.path)
    report = report_for(flight, replay_flight(flight, tracker="null"))
    assert report["tracker"] == "null"
    assert report["identical"] is False
    sp = report["setpoints"]
    assert sp["differing_steps"] > 0 and sp["first_difference"] is not None
    assert sp["max_abs_diff"].get("yaw_rate", 0.0) > 0.0
    assert report["tracker_vs_flight"]["mean_iou"] < 0.9
    assert report["groundtruth"]["replay"]["ao"] < report["groundtruth"]["flight"]["ao"]


def test_logged_tracker_reproduces_the_flight_without_rerunning_it(recorded: RecordedFlight) -> None:
    flight = load_flight(recorded.path)
    report = report_for(flight, replay_flight(flight, tracker="logged"))
    assert report["identical"] is True


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """`tu3-follow replay ...` in-process (the same parser and run() the console command uses)."""
    parser = argparse.ArgumentParser(prog="tu3-follow replay")
    add_arguments(parser)
    code = run(parser.parse_args(argv))
    return code, capsys.readouterr().out


def test_cli_with_compare_plots_and_video(recorded: RecordedFlight, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    softer = tmp_path / "softer.toml"
    softer.write_text((recorded.path / "config.toml").read_text().replace("yaw_kp = 1.5", "yaw_kp = 0.5"))
    assert "yaw_kp = 0.5" in softer.read_text()
    out = tmp_path / "report.json"
    code, stdout = _cli([str(recorded.path), "--report", str(out), "--compare", str(softer),
                         "--plots", str(tmp_path / "plots"), "--video", str(tmp_path / "replay.mp4")], capsys)
    assert code == 0
    report = json.loads(out.read_text())
    assert report["identical"] is True
    other = report["compare"]
    assert other["with"] == str(softer)
    assert other["report"]["identical"] is False
    assert other["vs_first_replay"]["differing_steps"] > 0
    assert other["vs_first_replay"]["max_abs_diff"]["yaw_rate"] > 0
    assert Path(report["plots"][0]).stat().st_size > 10_000
    assert report["video"]["frames"] == 60 and (tmp_path / "replay.mp4").stat().st_size > 10_000
    assert "identical" in stdout.splitlines()[0] and "yes" in stdout.splitlines()[1]
    # Lined up with the autopilot's side (the flight's own link.tlog): the same mode at the same moments.
    ap = report["autopilot"]
    assert ap["format"] == "tlog" and [m["mode"] for m in ap["modes"]] == ["GUIDED"]
    # (cycles before the tlog's first heartbeat have no log mode to compare with: about 3, and 5 when a
    # loaded machine delayed that heartbeat (seen at load 4 on 2 cores), so the bound is half the flight)
    assert len(recorded.records) // 2 <= ap["cycles_compared"] <= len(recorded.records)
    assert ap["mode_agreement"] == 1.0


def test_many_flights_in_parallel_with_a_summary(recorded: RecordedFlight, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    second = tmp_path / "second"
    shutil.copytree(recorded.path, second)
    out = tmp_path / "all.json"
    code, stdout = _cli([str(recorded.path), str(second), "--tracker", "logged", "--jobs", "2",
                         "--report", str(out)], capsys)
    assert code == 0
    reports = json.loads(out.read_text())["flights"]
    assert [Path(r["flight"]).name for r in reports] == [recorded.path.name, "second"]
    assert all(r["identical"] for r in reports)
    assert len([ln for ln in stdout.splitlines() if ln.startswith(("flight", "second"))]) == 3


def test_damaged_flight_replays_what_is_readable(recorded: RecordedFlight, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(recorded.path, bad)
    steps = (bad / "steps.jsonl").read_text().splitlines()
    cut = len(steps) // 2
    (bad / "steps.jsonl").write_text("\n".join(steps[:cut]) + "\n" + steps[cut][: len(steps[cut]) // 2])
    cycles = (bad / "cycles.jsonl").read_text().splitlines()
    cycles[3] = "{not json"
    (bad / "cycles.jsonl").write_text("\n".join(cycles) + "\n")
    frames = bad / "frames.pngs"
    frames.write_bytes(frames.read_bytes()[: frames.stat().st_size - 5000])
    flight = load_flight(bad)
    assert len(flight.steps) == cut
    assert any("steps.jsonl" in s and "cut-off last line" in s for s in flight.skipped)
    assert any(s.startswith("cycles.jsonl:4: unreadable line") for s in flight.skipped)
    assert any("beyond the end of frames.pngs" in s for s in flight.skipped)
    report = report_for(flight, replay_flight(flight))
    assert report["steps"] == cut and report["skipped"] == flight.skipped


@pytest.mark.parametrize("missing", ["meta.json", "steps.jsonl", "frames.pngs", "frames.csv", "config.toml"])
def test_a_missing_piece_is_a_clear_error(recorded: RecordedFlight, tmp_path: Path, missing: str) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(recorded.path, bad)
    (bad / missing).unlink()
    with pytest.raises(ReplayError, match=missing.replace(".", r"\.")):
        replay_flight(load_flight(bad))


def test_command_for_box_reproduces_init_boxes_exactly() -> None:
    """Any box the pipeline made from a command comes back from command_for_box bit for bit."""
    import random

    from app.pipeline import command_to_box
    from drivers.vehicle import TrackCommand, TrackCommandKind

    rng = random.Random(3)
    for _ in range(300):
        x1, y1 = rng.uniform(0, 0.9), rng.uniform(0, 0.9)
        cmd = TrackCommand(TrackCommandKind.RECTANGLE, x1, y1, rng.uniform(x1 + 0.01, 1.0), rng.uniform(y1 + 0.01, 1.0))
        box = command_to_box(cmd, 640, 480, 0.15)
        again, exact = command_for_box(box, 640, 480, 0.15)
        assert exact and command_to_box(again, 640, 480, 0.15) == box


def test_a_harness_flight_replays_identically_and_differs_with_another_tracker(tmp_path: Path) -> None:
    """The issue's case: the sim harness (mock ArduCopter over MAVLink, procedural camera, stepped clock)
    flies with the recorder attached; the replay sends exactly what the mock vehicle received."""
    import dataclasses

    runner = pytest.importorskip("sim_harness.runner")
    from app.recorder import FlightRecorder, RecorderConfig
    from sim_harness.scenarios import get_scenario

    class RecordedLoop(runner.ClosedLoop):  # type: ignore[misc,name-defined]
        """The harness's closed loop with a recorder attached to its pipeline before the first frame hook."""

        rec: FlightRecorder | None = None

        def _hooks(self, camera, record, result):  # type: ignore[no-untyped-def]
            if self.rec is None and self.pipeline is not None:
                p = self.pipeline
                self.rec = FlightRecorder(tmp_path, p.config, self.clock, RecorderConfig(frame_format="png"),
                                          name="harness")
                self.rec.start()
                p.source, p.tracker, p.link = self.rec.instrument(p.source, p.tracker, p.link)
                p.supervisor.link = p.link  # the harness built its pipeline first
                p.clock = self.rec.wrap_clock(p.clock)
                p.add_sink(self.rec)
                self.rec.attach_link(p.link.inner)
            super()._hooks(camera, record, result)

    scenario = dataclasses.replace(get_scenario("follow"), duration=8.0)
    loop = RecordedLoop(scenario, runner.RunOptions(tracker="kcf", width=320, height=240, progress=False, fps=15.0))
    result = loop.run()
    assert loop.rec is not None and loop.rec.path is not None
    loop.rec.stop()
    flight = load_flight(loop.rec.path)
    report = report_for(flight, replay_flight(flight))
    assert report["setpoints"]["flight_sends"] == len(result.setpoints) >= 10  # what the mock received
    assert report["identical"] is True and report["setpoints"]["differing_steps"] == 0
    other = report_for(flight, replay_flight(flight, tracker="null"))
    assert other["identical"] is False and other["setpoints"]["differing_steps"] > 0
