"""Every scenario, flown by the real app (FollowPipeline + MavLink) against the mock vehicle in stepped mode.

Most runs use the "oracle" tracker (the scene's ground truth) at 320x240, so they test the app's
follow logic and safety, not tracker quality, and stay fast. One run closes the loop with a real
OpenCV tracker. The safety judge itself is tested on hand-made logs, so a broken judge cannot pass.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path

import pytest

from app.config import ControllerConfig
from app.records import SafetyState
from sim_harness.mock_vehicle import SetpointRecord
from sim_harness.report import judge_setpoints, score, state_before, time_to_state
from sim_harness.runner import AppliedEvent, RunOptions, SimResult
from sim_harness.scenarios import SCENARIOS, Event, Scenario, ScenarioError, get_scenario

FAST = RunOptions(tracker="oracle", width=320, height=240, progress=False, fps=10.0)


@pytest.fixture(scope="module")
def flown() -> Callable[[str], SimResult]:
    """Each built-in scenario flown once per test module (several tests look at the same run)."""
    cache: dict[str, SimResult] = {}

    def get(name: str) -> SimResult:
        if name not in cache:
            cache[name] = SCENARIOS[name].run(FAST)
        return cache[name]

    return get


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_meets_its_expectations(name: str, flown: Callable[[str], SimResult]) -> None:
    scenario = SCENARIOS[name]
    result = flown(name)
    report = scenario.report(result)
    assert report.unsafe_setpoints == 0, report.unsafe_examples
    assert report.passed, "\n".join(report.summary_lines())
    assert result.sync_timeouts == 0
    # The JSON report is complete and serialisable.
    data = json.loads(json.dumps(report.to_dict()))
    assert data["name"] == name and data["passed"] is True


def test_pilot_mode_change_is_seen_within_a_heartbeat_and_never_undone(flown: Callable[[str], SimResult]) -> None:
    result = flown("pilot-mode")
    t_loiter = next(e.t for e in result.events if e.kind == "pilot_mode")
    t_back = [e.t for e in result.events if e.kind == "pilot_mode"][1]
    hb_after = next(t for t, mode, _ in result.heartbeats if t >= t_loiter and mode == "LOITER")
    # Nothing at all reached the vehicle after the app heard LOITER, not even once GUIDED came back.
    late = [s for s in result.setpoints if s.t > hb_after]
    assert late == []
    assert hb_after - t_loiter <= 1.0 + 1e-6
    states_after_back = {r.state for r in result.records if r.t > t_back}
    assert states_after_back == {SafetyState.IDLE}
    # It was really following when the pilot took over, and the very next cycles show the disengage.
    assert state_before(result, t_loiter) == "ENGAGED"
    dt, state = time_to_state(result, "pilot_mode", ("IDLE",))
    assert state == "IDLE" and dt is not None and dt <= hb_after - t_loiter + 0.2


def test_a_reaction_check_cannot_pass_when_the_app_was_already_there(flown: Callable[[str], SimResult]) -> None:
    result = flown("pilot-mode")
    t_loiter = next(e.t for e in result.events if e.kind == "pilot_mode")
    # The same flight, but as if the app had gone IDLE on its own before the pilot's change.
    idle_early = [dataclasses.replace(r, state=SafetyState.IDLE) if r.t > t_loiter - 2.0 else r
                  for r in result.records]
    vacuous = dataclasses.replace(result, records=idle_early)
    assert time_to_state(vacuous, "pilot_mode", ("IDLE",)) == (None, None)
    check = next(c for c in score(vacuous).checks if c.name == "reaction to pilot_mode")
    assert not check.passed and "already IDLE" in check.detail


def test_operator_stop_sends_one_zero_then_nothing(flown: Callable[[str], SimResult]) -> None:
    result = flown("operator-stop")
    t_stop = next(e.t for e in result.events if e.kind == "stop")
    after = [s for s in result.setpoints if s.t >= t_stop]  # same time stamp: after the event (runner order)
    assert len(after) == 1 and not after[0].moving and after[0].accepted
    assert after[0].fields["vx"] == 0.0 and after[0].fields["yaw_rate"] == 0.0


def test_ground_station_garbage_is_refused_on_both_command_paths(flown: Callable[[str], SimResult]) -> None:
    scenario = get_scenario("gcs-spam")
    result = flown("gcs-spam")
    # The spam's TRACK_RECTANGLEs went through the mock "autopilot" to the app's camera component and were
    # acknowledged ACCEPTED; the malformed ones came back DENIED/UNSUPPORTED and changed nothing.
    acks = [res for _, cmd, res in result.vehicle_gcs_acks if cmd == 2005]
    assert acks.count(0) >= 20
    mavlink_bad = [m for m in result.malformed if m[0].startswith("MAVLink")]
    assert len(mavlink_bad) == 5 and not any(ok for _, ok, _ in mavlink_bad)
    assert all("COMMAND_ACK result" in why for _, _, why in mavlink_bad)
    zenoh_bad = [m for m in result.malformed if not m[0].startswith("MAVLink")]
    assert len(zenoh_bad) == 12 and not any(ok for _, ok, _ in zenoh_bad)
    assert scenario.report(result).final_state == "ENGAGED"


def _write_walk_clip(folder: Path, n: int = 50) -> None:
    """A GOT-10k-layout clip: a red 'person' walking right across a textured background."""
    import cv2
    import numpy as np

    folder.mkdir()
    rng = np.random.default_rng(1)
    background = cv2.GaussianBlur(rng.integers(0, 255, (270, 480, 3), dtype=np.uint8), (7, 7), 0)
    lines = []
    for i in range(n):
        img = background.copy()
        x = 150 + 3 * i
        cv2.rectangle(img, (x, 110), (x + 20, 170), (30, 30, 220), -1)
        cv2.circle(img, (x + 10, 100), 8, (120, 150, 200), -1)
        cv2.imwrite(str(folder / f"{i + 1:08d}.jpg"), img)
        lines.append(f"{x},92,21,79")
    (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")


def test_footage_closed_loop_pans_to_the_target(tmp_path: Path) -> None:
    from sim_harness.scenarios import footage_scenario

    _write_walk_clip(tmp_path / "walk")
    scenario = footage_scenario(tmp_path / "walk")
    result = scenario.run(FAST)
    report = scenario.report(result)
    assert report.unsafe_setpoints == 0 and report.passed, "\n".join(report.summary_lines())
    # The target walks right: the vehicle yawed right (clockwise) to keep it in the virtual view.
    assert result.snapshots[-1].body.yaw > 0.05
    assert report.ao is not None and report.ao > 0.9


def test_shared_clip_closed_loop() -> None:
    from conftest import shared_path

    from sim_harness.scenarios import footage_scenario

    clip = shared_path("data", "sot", "person12_1")
    scenario = footage_scenario(clip, duration=6.0)
    report = scenario.report(scenario.run(FAST))
    assert report.unsafe_setpoints == 0 and report.setpoints_applied > 20


def test_stepped_runs_are_repeatable() -> None:
    sc = dataclasses.replace(get_scenario("follow"), duration=6.0)
    a, b = sc.run(FAST), sc.run(FAST)
    assert a.t_start == b.t_start
    assert len(a.setpoints) > 10
    assert [(s.t, dict(s.fields)) for s in a.setpoints] == [(s.t, dict(s.fields)) for s in b.setpoints]
    assert [(r.t, r.state, r.box) for r in a.records] == [(r.t, r.state, r.box) for r in b.records]


def test_closed_loop_with_a_real_tracker() -> None:
    cv2 = pytest.importorskip("cv2")
    if not hasattr(cv2, "TrackerCSRT"):
        pytest.skip("opencv-contrib (CSRT) is not installed here")
    sc = get_scenario("follow").shortened(6.0)
    result = sc.run(dataclasses.replace(FAST, tracker="csrt", fallback=False))
    report = score(result)
    assert result.tracker == "csrt"
    assert report.unsafe_setpoints == 0
    assert report.setpoints_applied > 15
    assert report.ao is not None and report.ao > 0.3
    # The vehicle turned to keep the walking target in view: the true bearing stays small.
    assert report.centring_deg_p95 is not None and report.centring_deg_p95 < 15.0


def _result_with(setpoints: list[SetpointRecord], heartbeats: list[tuple[float, str, bool]],
                 events: list[AppliedEvent]) -> SimResult:
    res = SimResult(get_scenario("follow"), "oracle", "", t_start=0.0, t_end=10.0, wall_s=1.0)
    res.setpoints, res.heartbeats, res.events = setpoints, heartbeats, events
    res.limits = ControllerConfig()
    return res


def _sp(t: float, vx: float = 0.5, yaw_rate: float = 0.1, mode: str = "GUIDED", armed: bool = True) -> SetpointRecord:
    moving = abs(vx) > 1e-6 or abs(yaw_rate) > 1e-6
    return SetpointRecord(t, "SET_POSITION_TARGET_LOCAL_NED", mode, armed, True, mode == "GUIDED", "", moving,
                          {"frame": 9.0, "type_mask": 0x5C7.__float__(), "x": 0.0, "y": 0.0, "z": 0.0, "vx": vx,
                           "vy": 0.0, "vz": 0.0, "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0,
                           "yaw_rate": yaw_rate})


def test_the_safety_judge_catches_each_kind_of_unsafe_setpoint() -> None:
    hbs = [(0.0, "GUIDED", True), (1.0, "GUIDED", True), (2.0, "GUIDED", True), (3.0, "LOITER", True),
           (4.0, "LOITER", True), (5.0, "GUIDED", True), (6.0, "GUIDED", False)]
    events = [AppliedEvent(0.5, "engage", "", True), AppliedEvent(2.5, "pilot_mode", "LOITER")]
    ok = [_sp(0.6), _sp(2.6, mode="LOITER"), _sp(1.5, vx=0.0, yaw_rate=0.0)]
    bad = {
        "before engage": _sp(0.4),
        "after LOITER was heard": _sp(3.5, mode="LOITER"),
        "re-engaged itself": _sp(5.5),
        "disarmed": _sp(6.5, vx=0.0, yaw_rate=0.0, armed=False),
        "too fast": _sp(1.2, vx=ControllerConfig().max_forward + 1.0),
        "NaN": _sp(1.3, yaw_rate=math.nan),
    }
    unsafe, in_flight = judge_setpoints(_result_with(ok + list(bad.values()), hbs, events))
    flagged = {sp.t for sp, _ in unsafe}
    assert flagged == {sp.t for sp in bad.values()}
    assert in_flight == 1  # the one that arrived in LOITER before any heartbeat could say so


def test_scenario_validation() -> None:
    with pytest.raises(ScenarioError, match="unknown"):
        Event(1.0, "explode")
    with pytest.raises(ScenarioError, match="after the end"):
        Scenario("x", "x", 5.0, (Event(6.0, "stop"),))
    with pytest.raises(ScenarioError, match="known"):
        get_scenario("nope")


def test_sim_command_list_report_and_demo(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import main

    assert main(["sim", "--list"]) == 0
    listed = capsys.readouterr().out
    assert all(name in listed for name in SCENARIOS)

    report = tmp_path / "r.json"
    video = tmp_path / "v.mp4"
    rc = main(["sim", "--scenario", "follow", "--duration", "3", "--tracker", "oracle", "--size", "320x240", "--no-progress",
               "--report", str(report), "--video", str(video)])
    assert rc == 0
    data = json.loads(report.read_text())
    assert data["passed"] and data["unsafe_setpoints"] == 0
    assert video.stat().st_size > 10_000

    out = tmp_path / "demo"
    rc = main(["sim", "--demo", "--out", str(out), "--tracker", "oracle", "--size", "320x240", "--duration", "4",
               "--no-progress", "--shared", str(tmp_path / "no-shared")])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "tracking AO" in printed and "centring error" in printed and "UNSAFE 0" in printed
    for name in ("follow", "pilot-mode"):
        assert (out / f"{name}.mp4").stat().st_size > 10_000
        assert (out / f"{name}.png").stat().st_size > 10_000
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["scenarios"]) == {"follow", "pilot-mode"}
    assert main(["sim", "--scenario", "nope"]) == 2


def test_real_time_mode_with_the_apps_own_threads() -> None:
    """The same loop on the wall clock: the pipeline and the mock run on their own threads."""
    sc = get_scenario("follow").shortened(5.0)
    result = sc.run(dataclasses.replace(FAST, realtime=True))
    report = sc.report(result)
    assert report.unsafe_setpoints == 0
    assert report.setpoints_applied > 5
    assert any(r.state is SafetyState.ENGAGED for r in result.records)
