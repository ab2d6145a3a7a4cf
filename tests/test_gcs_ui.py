"""The ground-station web view (issue 9): real zenoh on loopback, a real HTTP server, headless Chromium.

`ScriptedVehicle` stands in for the vehicle's telemetry side (app/telemetry.py's contract): it renders a
640x360 scene with one moving target, publishes `track` every frame, `status` at 2 Hz, the JPEG
`preview` only while its publisher has a matching subscriber, and answers `cmd` queries; once a follow
is accepted its track box is the target's true box, so "the box follows" is checkable.
"""

from __future__ import annotations

import json
import math
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import zenoh
from headless import chromium_browser
from loopback import free_port

from app.config import ZenohConfig
from app.gcs_ui.errors import CommandRejected, GcsUiError
from app.gcs_ui.gate import PageCommand, Unlocks, check_follow, parse_page_command, vehicle_request
from app.gcs_ui.server import GcsUi, UiConfig
from app.gcs_ui.vehicle import TrackInfo, VehicleSnapshot, VehicleWatch, key_for
from app.telemetry import open_session, zenoh_config

ROOT = Path(__file__).resolve().parents[1]
ARTEFACTS = ROOT / "out" / "test-artefacts"
TOKEN = "fly-safe-42-over-the-field"
FRAME_W, FRAME_H = 640, 360
#: Bounds a broken run only (2 busy cores can be slow); nothing asserts speed.
PAGE_TIMEOUT_MS = 40000


def wait_until(pred: Callable[[], Any], what: str, timeout: float = 20.0) -> Any:
    """Poll `pred` until truthy. The timeout only bounds a broken run; nothing asserts speed."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


# ------------------------------------------------------------------------------ the scripted vehicle


def _matching(publisher: zenoh.Publisher) -> bool:
    """Whether a subscriber matches (zenoh's stubs type `matching_status` as bool; it is a MatchingStatus)."""
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))


class ScriptedVehicle:
    """A vehicle's zenoh telemetry + command side with a scripted target and a perfect tracker."""

    def __init__(self, vehicle: str, port: int, fps: float = 15.0) -> None:
        self.vehicle = vehicle
        self.port = port
        self.period = 1.0 / fps
        self.commands: list[dict[str, Any]] = []
        self.previews_sent = 0
        self.gcs_contacts = 0
        self.k = 0
        self.engaged = False
        self.state, self.reason = "IDLE", "waiting for a follow command"
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None

    def target_box(self, k: int | None = None) -> tuple[float, float, float, float]:
        k = self.k if k is None else k
        cx = FRAME_W / 2 + 200 * math.sin(k * 0.04)
        cy = FRAME_H / 2 + 40 * math.sin(k * 0.07)
        return (cx - 30, cy - 45, 60.0, 90.0)

    def start(self) -> None:
        conf = {
            "mode": "peer",
            "listen": {"endpoints": [f"tcp/127.0.0.1:{self.port}"]},
            "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self._session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self._track = self._session.declare_publisher(key_for(self.vehicle, "track"))
        self._status = self._session.declare_publisher(key_for(self.vehicle, "status"))
        self.preview = self._session.declare_publisher(key_for(self.vehicle, "preview"))
        self._cmd = self._session.declare_queryable(key_for(self.vehicle, "cmd"), self._on_cmd)
        self._gcs = self._session.declare_subscriber(key_for(self.vehicle, "gcs"), self._on_gcs)
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="scripted-vehicle")
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._session is not None:
            self._session.close()
            self._session = None

    @property
    def watched(self) -> bool:
        return _matching(self.preview)

    def _on_gcs(self, _sample: zenoh.Sample) -> None:
        with self._lock:
            self.gcs_contacts += 1

    def _on_cmd(self, query: zenoh.Query) -> None:
        req = json.loads(query.payload.to_bytes()) if query.payload else {}
        with self._lock:
            self.commands.append(req)
            reply = self._decide(req)
        query.reply(query.key_expr, json.dumps(reply))

    def _decide(self, req: dict[str, Any]) -> dict[str, Any]:
        if req.get("token") != TOKEN:
            return {"accepted": False, "reason": "bad token", "state": self.state}
        if req.get("cmd") == "stop":
            was = self.state
            self.engaged, self.state, self.reason = False, "IDLE", "stop from the ground station"
            return {"accepted": True, "reason": f"{was} -> IDLE", "state": self.state}
        def hits(x: float, y: float, w: float, h: float) -> bool:
            if "bbox" in req:
                bx, by, bw, bh = req["bbox"]
                return bool(bx < x + w and x < bx + bw and by < y + h and y < by + bh)
            cx, cy = req["point"]
            return bool(x - 20 <= cx <= x + w + 20 and y - 20 <= cy <= y + h + 20)

        # The target moves while the operator draws (slowly, on two busy cores): a box on where it was
        # in the last 3 s counts, as a tracker's search window would.
        if not any(hits(*self.target_box(k)) for k in range(max(0, self.k - 45), self.k + 1)):
            return {"accepted": False, "reason": "no target under the box", "state": self.state}
        self.engaged, self.state, self.reason = True, "ENGAGED", "follow from the ground station"
        return {"accepted": True, "reason": "engaged", "state": self.state}

    def _render(self, box: tuple[float, float, float, float]) -> bytes:
        img = np.zeros((FRAME_H, FRAME_W, 3), np.uint8)
        img[:] = (70, 110, 60)
        for gx in range(0, FRAME_W, 40):
            cv2.line(img, (gx, 0), (gx, FRAME_H), (60, 95, 52), 1)
        x, y, w, h = (int(v) for v in box)
        cv2.rectangle(img, (x, y), (x + w, y + h), (40, 40, 200), -1)
        cv2.circle(img, (x + w // 2, y + 12), 10, (150, 180, 230), -1)
        ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 70])
        assert ok
        return jpeg.tobytes()

    def _loop(self) -> None:
        next_status = 0.0
        while not self._stop.wait(self.period):
            with self._lock:
                self.k += 1
                box = self.target_box()
                engaged, state, reason = self.engaged, self.state, self.reason
            track = {
                "seq": self.k,
                "box": list(box) if engaged else None,
                "score": 0.91 if engaged else None,
                "present": engaged,
                "state": state,
                "reason": reason,
                "fps": 1.0 / self.period,
                "latency": 0.045,
                "frame_size": [FRAME_W, FRAME_H],
            }
            self._track.put(json.dumps(track))
            now = time.monotonic()
            if now >= next_status:
                next_status = now + 0.5
                status = {"state": state, "reason": reason, "mode": "GUIDED", "armed": True, "link_age": 0.2,
                          "fps": 1.0 / self.period}
                self._status.put(json.dumps(status))
            if _matching(self.preview):  # encode only while someone watches; the seq pairs it with its track
                self.preview.put(self._render(box), attachment=json.dumps({"seq": self.k}))
                self.previews_sent += 1


# ------------------------------------------------------------------------------ fixtures


def running_vehicle() -> Iterator[ScriptedVehicle]:
    """A started ScriptedVehicle on a free loopback port, stopped afterwards: the `vehicle` fixture
    here and in test_command_paths."""
    v = ScriptedVehicle("tu3-test", free_port())
    v.start()
    try:
        yield v
    finally:
        v.stop()


vehicle = pytest.fixture(running_vehicle, name="vehicle")


def _ui(vehicle: ScriptedVehicle, **kw: Any) -> Iterator[GcsUi]:
    zc = ZenohConfig(mode="peer", listen=(), connect=(f"tcp/127.0.0.1:{vehicle.port}",))
    session = open_session(zenoh_config(zc), "the test's ground station")
    config = UiConfig(vehicle=vehicle.vehicle, port=0, token=TOKEN, **kw)
    ui = GcsUi(config, session)
    ui.start()
    try:
        yield ui
    finally:
        ui.stop()
        session.close()


@pytest.fixture
def ui(vehicle: ScriptedVehicle) -> Iterator[GcsUi]:
    yield from _ui(vehicle, vehicle_timeout=1.5, viewer_lease=1.0)


def http(ui: GcsUi, path: str, body: Any = None) -> tuple[int, dict[str, str], bytes]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(ui.url.rstrip("/") + path, data=data,
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def api(ui: GcsUi, path: str, body: Any = None) -> Any:
    return json.loads(http(ui, path, body)[2])


def live_state(ui: GcsUi) -> dict[str, Any]:
    return wait_until(lambda: (s := api(ui, "/api/state"))["alive"] and s["frame_size"] and s, "vehicle heard")


# ------------------------------------------------------------------------------ the gate, pure


def _snap(**kw: Any) -> VehicleSnapshot:
    base: dict[str, Any] = dict(
        vehicle="v", alive=True, heard_age=0.1, epoch="ab-1", track=None, track_age=0.1, status=None,
        status_age=None, state="IDLE", last_stop=None, frame_size=(640, 360), preview_seq=0, preview_age=None,
        preview_fps=None, preview_subscribed=False, viewers=0, bad_messages=0,
    )
    base.update(kw)
    return VehicleSnapshot(**base)


def _follow(bbox: Any = (10, 10, 50, 50), **kw: Any) -> PageCommand:
    return PageCommand("follow", bbox=bbox, epoch=kw.pop("epoch", "ab-1"), **kw)


@pytest.mark.parametrize(
    ("cmd", "snap", "needle"),
    [
        (_follow((100, 100, 0, 40)), _snap(), "box is 0x40 px"),
        (_follow((100, 100, 2, 2)), _snap(), "at least 4 px"),
        (_follow((600, 100, 80, 40)), _snap(), "outside the 640x360 frame"),
        (_follow((-30, 100, 80, 40)), _snap(), "outside the 640x360 frame"),
        (PageCommand("follow", point=(700, 10), epoch="ab-1"), _snap(), "point [700, 10] is outside"),
        (_follow(epoch="ab-0"), _snap(), "before the vehicle reconnected"),
        (_follow(epoch=None), _snap(), "before the vehicle reconnected"),
        (_follow(), _snap(alive=False, heard_age=7.25), "not heard for 7.2 s"),
        (_follow(), _snap(alive=False, heard_age=None), "never heard"),
        (_follow(), _snap(frame_size=None), "not reported its frame size"),
        (_follow(frame_size=(1280, 720)), _snap(), "1280x720 frame but the camera now sends 640x360"),
    ],
)
def test_gate_refuses_bad_follows_with_the_reason(cmd: PageCommand, snap: VehicleSnapshot, needle: str) -> None:
    with pytest.raises(CommandRejected, match=None) as exc:
        check_follow(cmd, snap)
    assert needle in str(exc.value)


def test_gate_passes_a_good_follow_and_clips_edge_slack() -> None:
    cmd = _follow((-0.3, 0, 640.6, 360.4), frame_size=(640, 360))
    check_follow(cmd, _snap())
    req = vehicle_request(cmd, TOKEN)
    assert req == {"cmd": "follow", "token": TOKEN, "bbox": [0.0, 0.0, 640.0, 360.0]}
    check_follow(PageCommand("follow", point=(0, 359), epoch="ab-1"), _snap())


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ([], "JSON object"),
        ({"cmd": "land"}, "cmd must be 'follow' or 'stop'"),
        ({"cmd": "follow"}, "exactly one of bbox"),
        ({"cmd": "follow", "bbox": [1, 2, 3], "point": [1, 2]}, "exactly one of bbox"),
        ({"cmd": "follow", "bbox": [1, 2, 3]}, "bbox must be a list of 4"),
        ({"cmd": "follow", "bbox": [1, 2, 3, float("nan")]}, "finite"),
        ({"cmd": "follow", "bbox": [1, 2, 3, True]}, "finite"),
        ({"cmd": "stop", "speed": 3}, "unknown key(s) in command: speed"),
    ],
)
def test_parse_page_command_names_the_problem(body: Any, needle: str) -> None:
    with pytest.raises(CommandRejected) as exc:
        parse_page_command(body)
    assert needle in str(exc.value)


def test_unlock_needs_the_token_and_sessions_are_per_page() -> None:
    unlocks = Unlocks(TOKEN, max_sessions=2)
    with pytest.raises(CommandRejected, match="wrong token"):
        unlocks.unlock("guess")
    with pytest.raises(CommandRejected, match="view-only"):
        unlocks.check(None)
    first = unlocks.unlock(TOKEN)
    unlocks.check(first)
    second, third = unlocks.unlock(TOKEN), unlocks.unlock(TOKEN)
    assert len({first, second, third}) == 3
    unlocks.check(third)
    with pytest.raises(CommandRejected):
        unlocks.check(first)  # the oldest lapsed


def test_track_message_parsing_is_tolerant_but_not_blind() -> None:
    t = TrackInfo.parse({"box": [1, 2, 3, 4], "score": 0.5, "present": True, "state": "ENGAGED",
                         "frame": {"width": 640, "height": 360}})
    assert t.box == (1.0, 2.0, 3.0, 4.0) and t.frame_size == (640, 360) and t.state == "ENGAGED"
    assert TrackInfo.parse({"box": None, "score": float("nan"), "width": 320, "height": 180}).frame_size == (320, 180)
    with pytest.raises(ValueError, match="track.box"):
        TrackInfo.parse({"box": "1,2,3,4"})


def test_config_rejects_bad_values_by_name() -> None:
    with pytest.raises(GcsUiError, match="token"):
        UiConfig(token="abc")
    with pytest.raises(GcsUiError, match="vehicle id"):
        UiConfig(vehicle="tu3/*", token=TOKEN)
    with pytest.raises(GcsUiError, match="port"):
        UiConfig(port=70000, token=TOKEN)


# ------------------------------------------------------------------------------ server + real zenoh


def test_liveness_epoch_and_leases_follow_the_injected_clock() -> None:
    """VehicleWatch on real zenoh with a ManualClock: gone after the timeout, a new epoch on return,
    the preview subscribed exactly while a lease is live."""
    from app.gcs_ui.vehicle import VehicleWatch
    from drivers.clock import ManualClock

    port = free_port()
    conf = {"mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    vehicle_side = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    gcs = open_session(zenoh_config(ZenohConfig(mode="peer", listen=(), connect=(f"tcp/127.0.0.1:{port}",))), "t")
    clock = ManualClock(100.0)
    watch = VehicleWatch(gcs, "v1", clock=clock, vehicle_timeout=3.0, viewer_lease=4.0)
    preview = vehicle_side.declare_publisher(key_for("v1", "preview"))
    watch.start()
    try:
        assert not watch.snapshot().alive and watch.snapshot().heard_age is None
        status = {"state": "ENGAGED", "reason": "following", "width": 640, "height": 360}

        def heard(n: int) -> bool:
            vehicle_side.put(key_for("v1", "status"), json.dumps(status))
            return watch.snapshot().status == status and watch.epoch().endswith(f"-{n}")

        wait_until(lambda: heard(1), "the first status")
        first = watch.snapshot()
        assert first.alive and first.frame_size == (640, 360) and first.state == "ENGAGED"
        clock.advance(3.5)
        assert not watch.snapshot().alive and watch.snapshot().heard_age == pytest.approx(3.5)
        status = {"state": "LOST", "reason": "target lost"}
        wait_until(lambda: heard(2), "the vehicle back, in a new epoch")
        again = watch.snapshot()
        assert again.alive and again.epoch != first.epoch
        assert again.last_stop == "ENGAGED->LOST: target lost"

        assert not _matching(preview)
        watch.touch_viewer("page")
        wait_until(lambda: _matching(preview), "the preview subscribed for a viewer")
        clock.advance(3.0)
        assert watch.expire_viewers() == 1 and _matching(preview)  # lease still live
        clock.advance(1.5)
        assert watch.expire_viewers() == 0
        wait_until(lambda: not _matching(preview), "the preview unsubscribed when the lease ran out")
        assert watch.snapshot().preview_subscribed is False
    finally:
        watch.stop()
        gcs.close()
        vehicle_side.close()


def test_bad_commands_get_a_reason_and_never_reach_the_vehicle(vehicle: ScriptedVehicle, ui: GcsUi) -> None:
    state = live_state(ui)
    box = list(vehicle.target_box())
    good = {"cmd": "follow", "bbox": box, "epoch": state["epoch"], "frame_size": [FRAME_W, FRAME_H]}

    locked = api(ui, "/api/cmd", good)
    assert locked["sent"] is False and "unlock it with the operator token" in locked["reason"]
    status, _, body = http(ui, "/api/unlock", {"token": "wrong"})
    assert status == 403 and "wrong token" in json.loads(body)["reason"]
    session = api(ui, "/api/unlock", {"token": TOKEN})["session"]

    bad = [
        ({**good, "bbox": [box[0], box[1], 0, 40]}, "box is 0x40 px"),
        ({**good, "bbox": [600, 300, 100, 100]}, "outside the 640x360 frame"),
        ({**good, "point": [10, 400], "bbox": None}, "outside the 640x360 frame"),
        ({**good, "epoch": state["epoch"].split("-")[0] + "-0"}, "before the vehicle reconnected"),
        ({**good, "frame_size": [320, 180]}, "320x180 frame"),
        ({"cmd": "follow", "bbox": "everything"}, "bbox must be a list"),
    ]
    for body_, needle in bad:
        res = api(ui, "/api/cmd", {**body_, "session": session})
        assert res["sent"] is False, res
        assert needle in res["reason"], res
    assert vehicle.commands == []  # nothing of the above was sent

    res = api(ui, "/api/cmd", {**good, "bbox": list(vehicle.target_box()), "session": session})
    assert res["sent"] and res["accepted"], res
    assert res["state"] == "ENGAGED"
    assert vehicle.commands[-1]["cmd"] == "follow" and vehicle.commands[-1]["token"] == TOKEN
    wait_until(lambda: api(ui, "/api/state")["state"] == "ENGAGED", "ENGAGED on the view")

    res = api(ui, "/api/cmd", {"cmd": "follow", "bbox": [5, 5, 40, 40], "epoch": state["epoch"],
                               "session": session})
    assert res["sent"] and not res["accepted"] and res["reason"] == "no target under the box"

    res = api(ui, "/api/cmd", {"cmd": "stop", "session": session})
    assert res["sent"] and res["accepted"]
    s = wait_until(lambda: (s := api(ui, "/api/state"))["state"] == "IDLE" and s, "IDLE after stop")
    assert s["last_stop"] == "ENGAGED->IDLE: stop from the ground station"


def test_preview_is_subscribed_only_while_a_page_polls(vehicle: ScriptedVehicle, ui: GcsUi) -> None:
    live_state(ui)
    assert not vehicle.watched and vehicle.previews_sent == 0  # nobody watching: the vehicle encodes nothing
    assert vehicle.gcs_contacts == 0  # and no ground-station contact is claimed
    # the subscription starts with the first poll: the first frame may take a poll or two
    status, headers, jpeg = wait_until(
        lambda: (r := http(ui, "/api/preview?after=0&viewer=a"))[0] != 204 and r, "a first preview frame"
    )
    assert status == 200 and headers["Content-Type"] == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (FRAME_H, FRAME_W, 3)
    seq = int(headers["X-Seq"])
    assert headers["X-Epoch"] == api(ui, "/api/state")["epoch"]  # a box drawn on it carries this epoch
    assert json.loads(headers["X-Track"])["frame_size"] == [FRAME_W, FRAME_H]
    status, headers, _ = http(ui, f"/api/preview?after={seq}&viewer=a")
    assert status == 204 or int(headers["X-Seq"]) > seq  # never the same frame twice
    assert vehicle.watched and api(ui, "/api/state")["viewers"] == 1
    def contact() -> bool:
        ui.watch.touch_viewer("a")  # keep watching
        return vehicle.gcs_contacts > 0

    wait_until(contact, "ground-station contact on tu3/<vehicle>/gcs while watched")
    wait_until(lambda: not vehicle.watched, "the preview unsubscribed once the lease ran out")
    assert api(ui, "/api/state")["preview_subscribed"] is False
    sent = vehicle.previews_sent
    time.sleep(0.5)
    assert vehicle.previews_sent == sent


def test_a_slow_page_gets_the_newest_frame_not_a_backlog(vehicle: ScriptedVehicle, ui: GcsUi) -> None:
    live_state(ui)
    http(ui, "/api/preview?after=0&viewer=slow")
    first = wait_until(lambda: (r := http(ui, "/api/preview?after=0&viewer=slow"))[0] == 200 and r, "a frame")
    seq0 = int(first[1]["X-Seq"])
    # the page is "busy" (stays subscribed, asks for nothing) while five more frames arrive
    def five_newer() -> bool:
        ui.watch.touch_viewer("slow")
        return ui.watch.snapshot().preview_seq >= seq0 + 5

    wait_until(five_newer, "five newer frames")
    newest = ui.watch.snapshot().preview_seq
    status, headers, _ = http(ui, f"/api/preview?after={seq0}&viewer=slow")
    assert status == 200
    assert int(headers["X-Seq"]) >= newest  # straight to the newest frame, not seq0 + 1: no backlog


def test_a_preview_is_paired_with_the_track_of_its_attached_seq() -> None:
    """The vehicle's {"seq": n} attachment picks frame n's box; without one, the newest track is used."""
    port = free_port()
    vehicle_session = open_session(zenoh_config(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))), "test vehicle")
    gcs_session = open_session(zenoh_config(ZenohConfig(listen=(), connect=(f"tcp/127.0.0.1:{port}",))), "test gcs")
    watch = VehicleWatch(gcs_session, "tu3-pair")
    watch.start()
    try:
        track_pub = vehicle_session.declare_publisher(key_for("tu3-pair", "track"))
        preview_pub = vehicle_session.declare_publisher(key_for("tu3-pair", "preview"))
        wait_until(lambda: _matching(track_pub), "the watch subscribed to track")
        for seq, x in ((5, 10.0), (6, 200.0)):
            track_pub.put(json.dumps({"seq": seq, "box": [x, 20.0, 30.0, 40.0], "state": "ENGAGED",
                                      "frame_size": [FRAME_W, FRAME_H]}))
        wait_until(lambda: (t := watch.snapshot().track) is not None and t.seq == 6, "both tracks heard")
        watch.touch_viewer("a")
        wait_until(lambda: _matching(preview_pub), "the watch subscribed to preview")
        ok, jpg = cv2.imencode(".jpg", np.zeros((FRAME_H, FRAME_W, 3), np.uint8))
        assert ok
        preview_pub.put(jpg.tobytes(), attachment=json.dumps({"seq": 5}))
        frame = watch.wait_preview(0, 10.0)
        assert frame is not None and frame.track is not None
        assert frame.track.seq == 5 and frame.track.box == (10.0, 20.0, 30.0, 40.0)  # its own frame, not the newest
        preview_pub.put(jpg.tobytes())  # an older vehicle that attaches nothing
        frame = watch.wait_preview(frame.seq, 10.0)
        assert frame is not None and frame.track is not None and frame.track.seq == 6
    finally:
        watch.stop()
        gcs_session.close()
        vehicle_session.close()


def test_a_vanished_vehicle_is_shown_and_gets_no_follow(vehicle: ScriptedVehicle, ui: GcsUi) -> None:
    state = live_state(ui)
    session = api(ui, "/api/unlock", {"token": TOKEN})["session"]
    vehicle.stop()
    gone = wait_until(lambda: not (s := api(ui, "/api/state"))["alive"] and s, "vehicle counted gone")
    assert gone["heard_age"] > 1.5
    res = api(ui, "/api/cmd", {"cmd": "follow", "bbox": [100, 100, 50, 50], "epoch": state["epoch"],
                               "session": session})
    assert not res["sent"] and "not heard for" in res["reason"]
    res = api(ui, "/api/cmd", {"cmd": "stop", "session": session})  # a stop is always tried
    assert res["sent"] and not res["accepted"] and "no reply from tu3/tu3-test/cmd" in res["reason"]
    assert vehicle.commands == []

    vehicle.start()  # back on the same endpoint: a new epoch, the old picture is stale
    back = wait_until(lambda: (s := api(ui, "/api/state"))["alive"] and s, "vehicle back")
    assert back["epoch"] != state["epoch"]
    res = api(ui, "/api/cmd", {"cmd": "follow", "bbox": list(vehicle.target_box()), "epoch": state["epoch"],
                               "session": session})
    assert not res["sent"] and "before the vehicle reconnected" in res["reason"]
    assert vehicle.commands == []


def test_loopback_server_refuses_foreign_host_headers(ui: GcsUi) -> None:
    req = urllib.request.Request(ui.url + "api/state", headers={"Host": "evil.example:8080"})
    with pytest.raises(urllib.error.HTTPError) as exc:
        urllib.request.urlopen(req, timeout=5)
    assert exc.value.code == 403
    status, _, body = http(ui, "/static/../server.py")
    assert status == 404
    status, headers, body = http(ui, "/")
    assert status == 200 and b"/static/app.js" in body and b"http" not in body.split(b"<body>")[1]


# ------------------------------------------------------------------------------ the browser (Done when)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One headless Chromium for the module (each test opens its own page)."""
    with chromium_browser() as b:
        yield b


def _drag(page: Any, box: tuple[float, float, float, float], margin: float = 15) -> None:
    x, y, w, h = box
    x0, y0 = page.evaluate("([x, y]) => tu3.frameToClient(x, y)", [max(0, x - margin), max(0, y - margin)])
    x1, y1 = page.evaluate("([x, y]) => tu3.frameToClient(x, y)", [min(FRAME_W, x + w + margin),
                                                                    min(FRAME_H, y + h + margin)])
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, steps=4)
    page.mouse.move(x1, y1, steps=4)
    page.mouse.up()


OVERLAY_PROBE = """() => {
  const s = tu3.state, t = tu3.pictureTrack, c = document.getElementById('view');
  if (!s || !t || !t.box) return null;
  const [x, y, w, h] = t.box, [fw, fh] = s.frame_size, g = c.getContext('2d');
  const px = (u) => Math.round(u * c.width / fw), py = (v) => Math.round(v * c.height / fh);
  const edge = g.getImageData(px(x + w / 2), py(y), 1, 1).data;
  const inside = g.getImageData(px(x + w / 2), py(y + h * 0.7), 1, 1).data;
  return {box: t.box, seq: t.seq, state: s.state, edge: [edge[0], edge[1], edge[2]],
          inside: [inside[0], inside[1], inside[2]]};
}"""


@pytest.mark.slow
def test_browser_watch_draw_follow_and_stop(vehicle: ScriptedVehicle, ui: GcsUi, browser: Any) -> None:
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    # bypass_csp: the page forbids eval, which Playwright needs for its own probes (not the page)
    page = browser.new_page(viewport={"width": 1100, "height": 620}, bypass_csp=True)
    page.set_default_timeout(PAGE_TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(ui.url)

    # live frames arrive (and only now does the vehicle encode previews)
    page.wait_for_function("tu3.frames >= 5")
    assert vehicle.watched and vehicle.previews_sent >= 5
    page.wait_for_function("tu3.state && tu3.state.alive && tu3.state.state === 'IDLE'")

    # a locked page cannot command
    _drag(page, vehicle.target_box())
    page.wait_for_function("document.getElementById('message').textContent.includes('view-only')")
    assert vehicle.commands == []

    page.fill("#token", "not-the-token")
    page.click("#unlock")
    page.wait_for_function("document.getElementById('message').textContent.includes('wrong token')")
    page.fill("#token", TOKEN)
    page.click("#unlock")
    page.wait_for_function("tu3.unlocked")

    # a zero-size drag is a click on a point: off the target, the vehicle rejects it and the page says why
    x0, y0 = page.evaluate("() => tu3.frameToClient(20, 20)")
    page.mouse.click(x0, y0)
    page.wait_for_function("document.getElementById('message').textContent.includes('no target under')")
    assert page.get_attribute("#message", "class") == "message rejected"

    # draw a box on the target: the vehicle engages and the page shows it
    _drag(page, vehicle.target_box())
    page.wait_for_function("document.getElementById('message').textContent.includes('follow accepted')")
    assert "bbox" in vehicle.commands[-1]
    page.wait_for_function("tu3.state.state === 'ENGAGED' && tu3.state.track.box")
    assert page.inner_text("#state") == "ENGAGED"

    # the drawn box follows the target: it moves, it is drawn in the ENGAGED colour where the track says
    seen: list[tuple[float, float, float, float]] = []
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (len(seen) < 2 or abs(seen[-1][0] - seen[0][0]) < 40):
        probe = page.evaluate(OVERLAY_PROBE)
        if probe is None:  # the first pictures after the engage were taken before it
            time.sleep(0.1)
            continue
        assert probe["state"] == "ENGAGED"
        r, g, b = probe["edge"]
        assert g > 180 and r < 150 and b < 150, probe  # #5ee36a on the box's top edge
        r, g, b = probe["inside"]
        assert r > 150 and g < 90 and b < 90, probe  # inside the box: the red target of that picture
        assert probe["box"] == pytest.approx(list(vehicle.target_box(probe["seq"])))  # the box of that frame
        seen.append(tuple(probe["box"]))
        time.sleep(0.25)
    assert abs(seen[-1][0] - seen[0][0]) >= 40, seen
    truth = [vehicle.target_box(k) for k in range(vehicle.k + 1)]
    for box in seen:  # every box shown is one the vehicle really tracked
        assert min(abs(box[0] - t[0]) + abs(box[1] - t[1]) for t in truth) < 1e-6
    shot = ARTEFACTS / "gcs_ui_engaged.png"
    page.screenshot(path=str(shot))
    print(f"screenshot: {shot}")

    # a second viewer watches the same follow but, not unlocked, cannot stop or redirect it
    n = len(vehicle.commands)
    other = browser.new_page(viewport={"width": 900, "height": 560}, bypass_csp=True)
    other.set_default_timeout(PAGE_TIMEOUT_MS)
    other.goto(ui.url)
    other.wait_for_function("tu3.frames >= 3 && tu3.state && tu3.state.state === 'ENGAGED'")
    assert other.is_disabled("#stop")
    other.keyboard.press("Escape")
    _drag(other, (100, 100, 60, 60))
    other.wait_for_function("document.getElementById('message').textContent.includes('view-only')")
    assert api(ui, "/api/state")["viewers"] == 2
    other.close()
    assert len(vehicle.commands) == n and vehicle.state == "ENGAGED"

    # Stop: the vehicle disengages, the page shows why
    page.click("#stop")
    page.wait_for_function("tu3.state.state === 'IDLE'")
    assert vehicle.commands[-1]["cmd"] == "stop"
    page.wait_for_function("document.getElementById('last-stop').textContent.includes('stop from the ground')")
    assert "stop accepted" in page.inner_text("#message")
    shot = ARTEFACTS / "gcs_ui_stopped.png"
    page.screenshot(path=str(shot))
    print(f"screenshot: {shot}")

    # the vehicle vanishes: a banner says so, and no follow is sent
    n = len(vehicle.commands)
    vehicle.stop()
    page.wait_for_function("!document.getElementById('banner').classList.contains('hidden')")
    assert "no data from vehicle tu3-test" in page.inner_text("#banner")
    _drag(page, (200, 100, 80, 80))
    page.wait_for_function("document.getElementById('message').textContent.includes('not heard for')")
    assert len(vehicle.commands) == n
    shot = ARTEFACTS / "gcs_ui_vehicle_gone.png"
    page.screenshot(path=str(shot))
    print(f"screenshot: {shot}")

    page.close()
    assert errors == []


# ------------------------------------------------------------------------------ the command line


def test_cli_serves_the_view_and_stops_cleanly_on_sigterm(vehicle: ScriptedVehicle, tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys

    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "gcs", "ui", "--vehicle", vehicle.vehicle, "--port", "0",
         "--connect", f"tcp/127.0.0.1:{vehicle.port}", "--token-file", str(token_file)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("ground-station view: http://127.0.0.1:"), line
        url = line.split()[2]

        def state() -> dict[str, Any]:
            with urllib.request.urlopen(url + "api/state", timeout=5) as r:
                return dict(json.loads(r.read()))

        s = wait_until(lambda: (s := state())["alive"] and s, "the CLI's view hears the vehicle")
        assert s["vehicle"] == vehicle.vehicle and s["frame_size"] == [FRAME_W, FRAME_H]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_cli_rejects_a_bad_vehicle_id() -> None:
    from app.cli import main

    assert main(["gcs", "ui", "--vehicle", "a/b", "--token", TOKEN]) == 2


# ------------------------------------------------------------------------------ the real harness vehicle


class HarnessVehicle:
    """The real vehicle side in real time: sim_harness's mock ArduCopter over loopback MAVLink, its
    procedural camera (rendered from the mock's pose), FollowPipeline and app.telemetry over zenoh.
    The tracker reports the scene's ground truth, so the test is about the view, not tracker quality.
    """

    def __init__(self, vehicle: str, port: int) -> None:
        from app.config import AppConfig
        from app.pipeline import FollowPipeline
        from app.telemetry import Telemetry
        from drivers.clock import MonotonicClock
        from drivers.mavlink_link import LinkConfig, MavLink
        from sim_harness.cameras import ProceduralCamera
        from sim_harness.mock_vehicle import MockVehicle, MockVehicleConfig
        from sim_harness.scene import CameraModel, Pose, SceneRenderer, default_scene
        from tracker.base import TrackResult, check_box, check_frame

        self.vehicle, self.port = vehicle, port
        clock = MonotonicClock()
        self.mock = MockVehicle(MockVehicleConfig(), clock)
        self.mock.open()

        def pose() -> Any:
            b = self.mock.snapshot().body
            return Pose(b.north, b.east, b.down, b.roll, b.pitch, b.yaw)

        model = CameraModel(FRAME_W, FRAME_H, 65.0, -10.0)
        self.camera = ProceduralCamera(SceneRenderer(default_scene(), model), pose, clock, 15.0)
        camera = self.camera

        class Oracle:
            name = "oracle"

            def __init__(self) -> None:
                self.box: Any = None

            def init(self, frame: np.ndarray, box: Any) -> None:
                check_frame(frame)
                self.box = check_box(box, frame)

            def update(self, frame: np.ndarray) -> Any:
                truth = camera.last_truth
                if truth is not None and truth.target.present and truth.target.box is not None:
                    self.box = truth.target.box
                    return TrackResult(self.box, 0.93, True)
                return TrackResult(self.box or (0.0, 0.0, 1.0, 1.0), 0.0, False)

        cfg = AppConfig()
        for key, value in (("machine.zenoh", {"listen": [f"tcp/127.0.0.1:{port}"]}), ("machine.vehicle_id", vehicle),
                           ("machine.camera_width", FRAME_W), ("machine.camera_height", FRAME_H),
                           ("smoother.hfov_deg", 65.0), ("controller.camera_pitch_deg", -10.0),
                           ("telemetry.preview_hz", 10.0), ("telemetry.preview_width", FRAME_W),
                           ("telemetry.command_token", TOKEN)):
            cfg = cfg.with_value(key, value)
        self.link = MavLink(LinkConfig(url=self.mock.client_url("udpout"),
                                       stream_rates={"ATTITUDE": 30.0, "GLOBAL_POSITION_INT": 5.0}), clock)
        self.pipeline = FollowPipeline(cfg, self.camera, Oracle(), self.link, clock)
        self.telemetry = Telemetry(cfg, self.pipeline, lambda: self.pipeline.latest_frame,
                                   lambda: self.pipeline.stats)

    def start(self) -> None:
        self.link.start()
        self.mock.start()
        wait_until(lambda: self.link.state.heartbeats > 0 and math.isfinite(self.link.state.t_attitude),
                   "the app's link hears the mock vehicle")
        self.mock.pilot_arm_takeoff(5.0, "GUIDED")
        self.pipeline.attach_link_handlers()
        self.camera.open()
        self.pipeline.add_sink(self.telemetry.sink)
        self.telemetry.start()
        self.pipeline.start()

    def stop(self) -> None:
        self.pipeline.stop()
        self.telemetry.stop()
        self.link.stop()
        self.mock.stop()
        self.camera.close()


@pytest.fixture
def harness() -> Iterator[HarnessVehicle]:
    try:
        rig = HarnessVehicle("tu3-sim", free_port())
    except ImportError as exc:
        pytest.skip(f"the sim harness / flight app is not complete here: {exc}")
    rig.start()
    try:
        yield rig
    finally:
        rig.stop()


@pytest.mark.slow
def test_browser_against_the_harness_vehicle(harness: HarnessVehicle, browser: Any) -> None:
    """Issue 9's "Done when" against the real app: mock ArduCopter + FollowPipeline + app.telemetry."""
    from app.records import SafetyState

    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    zc = ZenohConfig(mode="peer", listen=(), connect=(f"tcp/127.0.0.1:{harness.port}",))
    session = open_session(zenoh_config(zc), "the test's ground station")
    config = UiConfig(vehicle=harness.vehicle, port=0, token=TOKEN)
    ui = GcsUi(config, session)
    ui.start()
    try:
        assert harness.telemetry.previews == 0  # nobody watching: no JPEG encoded on the vehicle
        page = browser.new_page(viewport={"width": 1100, "height": 620}, bypass_csp=True)
        page.set_default_timeout(PAGE_TIMEOUT_MS)
        page.goto(ui.url)
        page.wait_for_function("tu3.frames >= 5 && tu3.state && tu3.state.alive && tu3.state.frame_size")
        assert harness.telemetry.previews >= 5
        assert page.evaluate("tu3.state.frame_size") == [FRAME_W, FRAME_H]
        page.fill("#token", TOKEN)
        page.click("#unlock")
        page.wait_for_function("tu3.unlocked")

        def truth_on_screen() -> Any:  # what the operator sees: the scene's truth for the picture shown
            truth = harness.camera.truths.get(page.evaluate("tu3.pictureTrack && tu3.pictureTrack.seq"))
            return truth if truth is not None and truth.target.box is not None else None

        truth = wait_until(truth_on_screen, "a picture with the target in view")
        n_setpoints = len(harness.mock.setpoints)
        _drag(page, truth.target.box, margin=8)
        page.wait_for_function("document.getElementById('message').textContent.includes('follow accepted')")
        wait_until(lambda: harness.pipeline.state in (SafetyState.ENGAGED, SafetyState.COASTING),
                   "the pipeline follows")
        page.wait_for_function("['ENGAGED', 'COASTING'].includes(tu3.state.state) && tu3.state.track.box")
        # the vehicle is being commanded, and the page's box is the one the tracker reported for that frame
        wait_until(lambda: len(harness.mock.setpoints) > n_setpoints + 10, "setpoints reach the mock vehicle")
        boxes = []
        for _ in range(8):
            track = page.evaluate("tu3.state.track")
            truth = harness.camera.truths.get(track["seq"])
            if track["present"] and truth is not None and truth.target.box is not None:
                assert track["box"] == pytest.approx(list(truth.target.box), abs=1e-6)
                boxes.append(tuple(track["box"]))
            time.sleep(0.3)
        assert len(boxes) >= 4 and len(set(boxes)) >= 2, boxes  # it moves with the target
        shot = ARTEFACTS / "gcs_ui_harness_engaged.png"
        page.screenshot(path=str(shot))
        print(f"screenshot: {shot}")

        page.click("#stop")
        page.wait_for_function("tu3.state.state === 'IDLE'")
        assert harness.pipeline.state is SafetyState.IDLE
        # the reason is shown; "last stop" names the stop of motion (the stop itself, or an earlier
        # ENGAGED->LOST when the real loop lost the target first)
        page.wait_for_function("document.getElementById('reason').textContent.includes('stop from zenoh')")
        assert "->" in page.inner_text("#last-stop")
        shot = ARTEFACTS / "gcs_ui_harness_stopped.png"
        page.screenshot(path=str(shot))
        print(f"screenshot: {shot}")
        page.close()
        wait_until(lambda: not ui.watch.snapshot().preview_subscribed, "the preview unsubscribed after the page left")
    finally:
        ui.stop()
        session.close()
