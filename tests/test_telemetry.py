"""zenoh telemetry on loopback: track per frame, status on change, preview only when watched, the cmd queryable."""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import pytest
from loopback import free_port
from test_safety import DT, Rig, make_rig

from app.config import AppConfig, ZenohConfig
from app.records import SafetyState
from app.telemetry import Telemetry, keys, open_session, zenoh_config

WAIT = 15.0  # an upper bound for zenoh deliveries under load, not a measured time


@dataclass
class ZRig:
    rig: Rig
    tel: Telemetry
    gcs: Any  # the ground station's zenoh session
    k: dict[str, str]

    def subscribe(self, name: str) -> queue.Queue[bytes]:
        """Subscribe and wait until the vehicle's publisher sees the subscription."""
        q: queue.Queue[bytes] = queue.Queue()
        self._await_subscription(name, self.gcs.declare_subscriber(self.k[name], lambda s: q.put(s.payload.to_bytes())))
        return q

    def subscribe_samples(self, name: str) -> queue.Queue[tuple[bytes, bytes | None]]:
        """As `subscribe`, keeping each sample's zenoh attachment (None when it has none)."""
        q: queue.Queue[tuple[bytes, bytes | None]] = queue.Queue()

        def put(s: Any) -> None:
            q.put((s.payload.to_bytes(), None if s.attachment is None else s.attachment.to_bytes()))

        self._await_subscription(name, self.gcs.declare_subscriber(self.k[name], put))
        return q

    def _await_subscription(self, name: str, sub: Any) -> None:
        self._subs.append(sub)
        deadline = time.monotonic() + WAIT
        while not self.tel.has_subscribers(name):
            assert time.monotonic() < deadline, f"{name}: the subscription never reached the vehicle"
            time.sleep(0.01)

    def query(self, payload: bytes) -> dict[str, Any]:
        for reply in self.gcs.get(self.k["cmd"], payload=payload, timeout=WAIT):
            assert reply.ok is not None
            return dict(json.loads(reply.ok.payload.to_bytes()))
        raise AssertionError("no reply from the cmd queryable")

    def __post_init__(self) -> None:
        self._subs: list[Any] = []


def make_zrig(**telemetry: Any) -> Iterator[ZRig]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = AppConfig().with_value("machine.zenoh", {"listen": [ep]})
    for key, value in telemetry.items():
        cfg = cfg.with_value(key, value)
    for rig in make_rig(cfg):
        tel = Telemetry(cfg, rig.pipeline)
        rig.pipeline.add_sink(tel.sink)
        tel.start()
        gcs = open_session(zenoh_config(ZenohConfig(listen=(), connect=(ep,))), "test gcs")
        try:
            deadline = time.monotonic() + WAIT
            while not list(gcs.info.peers_zid()):
                assert time.monotonic() < deadline, "gcs session never connected"
                time.sleep(0.01)
            yield ZRig(rig, tel, gcs, keys(cfg.machine.vehicle_id))
        finally:
            gcs.close()
            tel.stop()


@pytest.fixture
def z() -> Iterator[ZRig]:
    yield from make_zrig(**{"telemetry.status_hz": 0.01, "telemetry.preview_hz": 0.0})


def next_json(q: queue.Queue[bytes], pred: Any = lambda d: True) -> dict[str, Any]:
    deadline = time.monotonic() + WAIT
    while True:
        d = json.loads(q.get(timeout=max(0.01, deadline - time.monotonic())))
        if pred(d):
            return dict(d)


def test_track_every_frame_and_status_on_each_transition(z: ZRig) -> None:
    track, status = z.subscribe("track"), z.subscribe("status")
    z.rig.pipeline.step()
    first = next_json(track)
    assert first["state"] == "IDLE" and first["frame_size"] == [480, 270] and first["box"] is None
    z.rig.engage_right()
    engaged = next_json(status, lambda d: d["state"] == "ENGAGED")  # status_hz is 0.01: only a transition sends it
    assert engaged["mode"] == "GUIDED" and engaged["armed"] is True and engaged["vehicle"] == "tu3-01"
    msg = next_json(track, lambda d: d["state"] == "ENGAGED" and d["box"] is not None)
    assert msg["box"] == [300.0, 110.0, 60.0, 60.0] and msg["score"] == pytest.approx(0.9)
    assert msg["bearing_deg"] > 0 and "latency" in msg and "fps" in msg
    z.rig.tracker.score = 0.1
    z.rig.tick()
    coasting = next_json(status, lambda d: d["state"] == "COASTING")
    assert "score 0.10 < 0.50" in coasting["reason"]


def test_commands_and_replies(z: ZRig) -> None:
    z.rig.pipeline.step()
    r = z.query(b"not json")
    assert r["accepted"] is False and r["state"] == "IDLE" and "not valid JSON" in r["reason"]
    r = z.query(json.dumps({"cmd": "fly"}).encode())
    assert not r["accepted"] and "unknown command 'fly'" in r["reason"]
    r = z.query(json.dumps({"cmd": "follow", "bbox": [1, 2, 3]}).encode())
    assert not r["accepted"] and "bbox must be a list of 4 numbers" in r["reason"]
    r = z.query(json.dumps({"cmd": "follow", "bbox": [10, 10, 50, 50], "extra": 1}).encode())
    assert not r["accepted"] and "unexpected field 'extra'" in r["reason"]
    r = z.query(json.dumps({"cmd": "status"}).encode())
    assert r["accepted"] and r["state"] == "IDLE"
    r = z.query(json.dumps({"cmd": "follow", "bbox": [300, 110, 60, 60]}).encode())
    assert r["accepted"], r
    assert z.tel.rejected == 4


def test_token_is_required_when_configured() -> None:
    for z in make_zrig(**{"telemetry.command_token": "s3cret", "telemetry.preview_hz": 0.0}):
        r = z.query(json.dumps({"cmd": "status"}).encode())
        assert not r["accepted"] and "wrong token" in r["reason"]
        r = z.query(json.dumps({"cmd": "status", "token": "nope"}).encode())
        assert not r["accepted"]
        r = z.query(json.dumps({"cmd": "status", "token": "s3cret"}).encode())
        assert r["accepted"]


def test_preview_only_while_someone_watches() -> None:
    for z in make_zrig(**{"telemetry.status_hz": 0.01, "telemetry.preview_hz": 0.0,
                          "telemetry.preview_width": 240}):  # frames are 480 wide: a real downscale
        z.rig.pipeline.step()
        assert not z.tel.publish_preview()  # nobody subscribed: nothing encoded
        previews = z.subscribe_samples("preview")
        assert z.tel.publish_preview()
        jpg, attachment = previews.get(timeout=WAIT)
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[1] == 240
        frame = z.rig.pipeline.latest_frame
        assert frame is not None and attachment is not None
        assert json.loads(attachment) == {"seq": frame.seq}  # pairs the picture with that frame's track message


def test_preview_defaults_follow_issue_9() -> None:
    tcfg = AppConfig().telemetry
    assert 10.0 <= tcfg.preview_hz <= 15.0 and tcfg.preview_width == 640


def test_ground_station_heartbeat_keeps_a_hold_policy_following() -> None:
    for z in make_zrig(**{"safety.gcs_loss_policy": "hold", "safety.gcs_timeout": 0.5, "telemetry.preview_hz": 0.0}):
        z.rig.engage_right()
        for _ in range(int(0.6 / DT)):
            z.rig.tick()
        assert z.rig.pipeline.state is SafetyState.HOLD
        before = z.rig.pipeline.stats
        z.gcs.put(z.k["gcs"], b"alive")
        deadline = time.monotonic() + WAIT
        while True:  # the put arrives on a zenoh thread; step until the pipeline has seen it
            rec = z.rig.tick()
            if rec is not None and rec.state is SafetyState.ENGAGED:
                break
            assert time.monotonic() < deadline, "the ground-station heartbeat never counted"
        assert z.rig.pipeline.stats.frames > before.frames
