"""The follow loop's latency budget (issue 24): every frame cycle's stages are marked, the summary names
each stage and each record sink, and a config that still carries the retired rate-limit key loads."""

from __future__ import annotations

import logging

import pytest
from test_safety import make_rig

from app.config import AppConfig, from_dict
from app.latency import CycleMarks, LatencyBudget, sink_name
from app.telemetry import Telemetry


def test_every_following_frame_is_marked_stage_by_stage() -> None:
    for rig in make_rig():
        budget = LatencyBudget(rig.clock.now)  # the clock the rig's frames are stamped with
        rig.pipeline.latency = budget
        rig.engage_right()
        for _ in range(10):
            rig.tick()
        summary = budget.summary()
        following = summary["capture->sent"]["n"]
        assert following >= 10  # one per frame that sent a setpoint
        for stage in ("capture->read", "read->tracked", "tracked->decided", "decided->sent", "sink list",
                      "capture->published"):
            assert summary[stage]["n"] == following, (stage, summary)
        assert summary["capture->published (all frames)"]["n"] == len(budget) >= following
        assert all(s["p50"] <= s["p99"] <= s["max"] for s in summary.values())


def test_the_summary_adds_up_from_the_marks() -> None:
    budget = LatencyBudget()
    budget.add(CycleMarks(1.000, 1.001, 1.009, 1.0095, 1.0105, (("FlightRecorder", 1.011), ("Telemetry", 1.012))))
    budget.add(CycleMarks(2.000, 2.002, 2.010, 2.011, None, (("Telemetry", 2.012),)))  # sent nothing
    s = budget.summary()
    assert s["capture->sent"] == {"n": 1, "p50": 10.5, "p99": 10.5, "max": 10.5}
    assert s["read->tracked"]["p50"] == pytest.approx(8.0) and s["sink Telemetry"]["p50"] == pytest.approx(1.0)
    assert s["capture->published"]["p50"] == pytest.approx(12.0)
    assert s["capture->published (all frames)"]["n"] == 2


def test_sink_names() -> None:
    cfg = AppConfig().with_value("telemetry.enabled", False)
    telemetry = Telemetry(cfg, object())

    def offer_latest(record: object) -> None: ...

    assert sink_name(telemetry.sink) == "Telemetry"
    assert sink_name(offer_latest) == "test_sink_names"
    assert sink_name([].append) == "list"


def test_a_config_with_the_retired_tolerance_key_loads_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="app.config"):
        cfg = from_dict({"safety": {"setpoint_rate_tolerance": 0.25, "setpoint_rate_hz": 30.0}}, "<old flight>")
    assert cfg.safety.setpoint_rate_hz == 30.0
    assert any("setpoint_rate_tolerance is no longer used" in r.getMessage() for r in caplog.records)


def test_a_helper_thread_makes_itself_nicer_and_the_caller_keeps_its_priority() -> None:
    import os
    import threading

    from app.threads import HELPER_NICE, lower_priority

    if not hasattr(os, "setpriority"):
        pytest.skip("no per-thread nice on this OS")
    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    seen: list[tuple[bool, int]] = []

    def helper() -> None:
        ok = lower_priority()
        seen.append((ok, os.getpriority(os.PRIO_PROCESS, threading.get_native_id())))

    t = threading.Thread(target=helper)
    t.start()
    t.join()
    assert seen == [(True, min(19, mine + HELPER_NICE))]
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine
