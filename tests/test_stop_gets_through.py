"""The Stop always gets through `gcs ui` (issue 24).

With its 32 connection slots held by a local process (idle or slow connections), the operator's Stop got
HTTP 503, every time, for up to the 10 s socket timeout. Here slow clients on loopback hold every
general slot (and then the stop-only reserve as well) by trickling a request one byte at a time, and the
Stop is pressed the way the page does it (POST /api/cmd, retried on 503): it is served, and the vehicle
is told to stop. Bounded loops and counts, no timed assertion.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from test_command_paths import address, post
from test_gcs_ui import PAGE_TIMEOUT_MS, TOKEN, ScriptedVehicle, _drag, live_state, running_vehicle
from test_gcs_ui import _ui as make_ui
from test_gcs_ui import browser as browser  # noqa: F401 - the module's Chromium fixture

from app.gcs_ui.server import GENERAL, RESERVE, GcsUi, Slots

vehicle = pytest.fixture(running_vehicle, name="vehicle")

GENERAL_SLOTS, RESERVE_SLOTS = 6, 2


@pytest.fixture
def ui(vehicle: ScriptedVehicle) -> Iterator[GcsUi]:
    # Slow clients on a general slot are given all the time in the world (30 s): the reserve must carry
    # the Stop on its own. A reserve slot waits 1 s for its request.
    yield from make_ui(vehicle, max_connections=GENERAL_SLOTS, reserved_for_stop=RESERVE_SLOTS,
                       request_timeout=30.0, reserve_timeout=1.0, socket_timeout=30.0)


class SlowClients:
    """`n` connections (from `source`: any 127.x address is loopback) that each send a request line and
    then one header byte every 0.2 s, forever."""

    def __init__(self, ui: GcsUi, n: int, source: str = "127.0.0.1") -> None:
        self.socks = [socket.create_connection(address(ui), source_address=(source, 0)) for _ in range(n)]
        for s in self.socks:
            s.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._trickle, daemon=True)
        self._thread.start()

    def _trickle(self) -> None:
        while not self._stop.wait(0.2):
            for s in self.socks:
                with contextlib.suppress(OSError):  # the server closed it (a reserve slot's deadline)
                    s.sendall(b"a")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in self.socks:
            s.close()


def _wait_slots_free(ui: GcsUi) -> None:
    """Until the server has released every slot: a request answered a moment ago can still hold one
    while its handler thread ends (on a loaded machine the next slow client then lands in the reserve)."""
    httpd: Any = ui._httpd  # noqa: SLF001 - the test reads the server's own slot count
    for _ in range(500):
        if not any(httpd.slots.in_use().values()):
            return
        threading.Event().wait(0.02)
    raise AssertionError(f"slots still held before the slow clients came: {httpd.slots.in_use()}")


def _wait_slots(ui: GcsUi, general: int, reserve: int) -> None:
    """Until the slow clients hold `general` general slots and have taken `reserve` reserve slots. A
    reserve slot is reaped 1 s after it was taken, so one already reaped counts as taken: on a loaded
    machine the poll can miss the second in which it was held."""
    httpd: Any = ui._httpd  # noqa: SLF001 - the test reads the server's own slot count
    for _ in range(500):
        used = httpd.slots.in_use()
        if used[GENERAL] >= general and used[RESERVE] + httpd.reaped >= reserve:
            return
        threading.Event().wait(0.02)
    raise AssertionError(f"the slow clients never held the slots: {httpd.slots.in_use()}, reaped {httpd.reaped}")


def press_stop(ui: GcsUi, session: str, tries: int = 40) -> tuple[int, dict[str, Any], int]:
    """What the page's STOP does: POST the stop, again after 250 ms while the view answers 503 (or drops
    the connection). Returns (status, reply, tries used)."""
    body = json.dumps({"cmd": "stop", "session": session}).encode()
    for i in range(1, tries + 1):
        try:
            status, reply = post(ui, "/api/cmd", body)
        except (OSError, ValueError):  # refused outright: a bare 503 with no JSON, or a reset
            status, reply = 503, {}
        if status != 503:
            return status, reply, i
        threading.Event().wait(0.25)
    return 503, {}, tries


def _unlock(ui: GcsUi) -> str:
    live_state(ui)
    status, reply = post(ui, "/api/unlock", json.dumps({"token": TOKEN}).encode())
    assert status == 200
    return str(reply["session"])


def test_stop_is_served_while_slow_clients_hold_every_general_slot(vehicle: ScriptedVehicle, ui: GcsUi) -> None:
    session = _unlock(ui)
    _wait_slots_free(ui)  # the unlock request must not still hold the slot the last slow client needs
    slow = SlowClients(ui, GENERAL_SLOTS)
    try:
        _wait_slots(ui, GENERAL_SLOTS, 0)
        status, reply = post(ui, "/api/cmd", b'{"cmd": "follow", "bbox": [1, 1, 50, 50]}')
        assert status == 503 and "only a stop" in reply["reason"]  # the reserve serves nothing else
        status, reply, tries = press_stop(ui, session)
        assert status == 200 and reply["sent"] and reply["accepted"], reply
        assert tries == 1  # the reserve was free: the first press went through
        assert any(c.get("cmd") == "stop" for c in vehicle.commands)  # the vehicle was told to stop
    finally:
        slow.close()


def test_stop_is_served_when_the_reserve_is_held_too(vehicle: ScriptedVehicle, ui: GcsUi) -> None:
    session = _unlock(ui)
    _wait_slots_free(ui)  # the unlock request must not still hold the slot the last slow client needs
    slow = SlowClients(ui, GENERAL_SLOTS + RESERVE_SLOTS)
    try:
        _wait_slots(ui, GENERAL_SLOTS, RESERVE_SLOTS)
        before = sum(1 for c in vehicle.commands if c.get("cmd") == "stop")
        status, reply, tries = press_stop(ui, session)
        assert status == 200 and reply["sent"] and reply["accepted"], (status, reply)
        assert sum(1 for c in vehicle.commands if c.get("cmd") == "stop") == before + 1
        httpd: Any = ui._httpd  # noqa: SLF001
        assert httpd.reaped >= 1  # a slow reserve holder was shut down at its deadline
        print(f"\n[stop] served after {tries} presses with all {GENERAL_SLOTS} + {RESERVE_SLOTS} slots held")
    finally:
        slow.close()


def test_slots_admit_per_client_then_the_reserve_then_nobody() -> None:
    slots = Slots(general=4, per_client=2, reserve=1)
    assert [slots.admit("a") for _ in range(2)] == [GENERAL, GENERAL]
    assert slots.admit("a") == RESERVE  # a's share of general slots is used up
    assert slots.admit("a") is None
    assert [slots.admit("b") for _ in range(2)] == [GENERAL, GENERAL]  # another address still gets in
    slots.release(RESERVE, "a")
    slots.release(GENERAL, "a")
    assert slots.admit("a") == GENERAL and slots.in_use() == {GENERAL: 4, RESERVE: 0}


@pytest.mark.slow
def test_the_page_stop_works_while_another_local_client_holds_all_it_may(vehicle: ScriptedVehicle,
                                                                        browser: Any) -> None:
    """The browser view itself: a second local process (127.0.0.2) holds its 4 general slots and both
    reserve slots with slow connections; the operator's page (127.0.0.1) still gets its own slots, and
    pressing STOP stops the vehicle. Without the per-client limit that process would hold all 8."""
    for ui in make_ui(vehicle, max_connections=8, max_per_client=4, reserved_for_stop=2, request_timeout=30.0,
                      reserve_timeout=30.0, socket_timeout=30.0):
        page = browser.new_page(viewport={"width": 1100, "height": 620}, bypass_csp=True)
        page.set_default_timeout(PAGE_TIMEOUT_MS)
        try:
            page.goto(ui.url)
            page.wait_for_function("tu3.frames >= 3 && tu3.state && tu3.state.alive")
            page.fill("#token", TOKEN)
            page.click("#unlock")
            page.wait_for_function("tu3.unlocked")
            _drag(page, vehicle.target_box())
            page.wait_for_function("tu3.state.state === 'ENGAGED'")
            slow = SlowClients(ui, 4 + RESERVE_SLOTS + 2, source="127.0.0.2")  # 2 more than it may hold
            try:
                _wait_slots(ui, 4, RESERVE_SLOTS)
                page.click("#stop")
                page.wait_for_function("tu3.state.state === 'IDLE'")
                assert vehicle.commands[-1]["cmd"] == "stop" and not vehicle.engaged
                assert "stop accepted" in page.inner_text("#message")
            finally:
                slow.close()
        finally:
            page.close()
