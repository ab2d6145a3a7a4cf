"""MavLink against a second pymavlink endpoint over loopback UDP that plays ArduCopter and a ground station.

Every check decodes the real bytes the link sent. The link listens on udpin:127.0.0.1:0 (a free port),
so these tests run in parallel with anything else.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from loopback import free_port, mavlink_peer, recv_match, wait_until
from pymavlink import mavutil, quaternion
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.clock import ManualClock, MonotonicClock
from drivers.errors import LinkConfigError, LinkError
from drivers.mavlink_link import (
    ATTITUDE_MASK,
    VELOCITY_YAWRATE_MASK,
    LinkConfig,
    MavLink,
    euler_to_quaternion,
    parse_url,
    probe_link,
)
from drivers.vehicle import AttitudeTarget, GimbalPitchYaw, VelocityYawRate

GUIDED, LOITER = 4, 5


class Peer:
    """A pymavlink endpoint speaking MAVLink 2 to the link from (sysid, compid)."""

    def __init__(self, port: int, sysid: int, compid: int, key: bytes | None = None) -> None:
        self.conn: Any = mavlink_peer(port, sysid, compid, key)
        self.mav: Any = self.conn.mav

    def recv(self, mtype: str, cond: Callable[[Any], bool] = lambda m: True, timeout: float = 3.0) -> Any:
        m = recv_match(self.conn, mtype, cond, timeout)
        if m is None:
            raise AssertionError(f"no {mtype} matching the condition within {timeout} s")
        return m

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def close(self) -> None:
        self.conn.close()


def copter_heartbeat(peer: Peer, custom_mode: int = LOITER, armed: bool = False) -> None:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    peer.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom_mode,
                            mavlink.MAV_STATE_ACTIVE)


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock(100.0)


@pytest.fixture
def link(clock: ManualClock) -> Iterator[MavLink]:
    lk = MavLink(LinkConfig(url="udpin:127.0.0.1:0"), clock)
    lk.start()
    yield lk
    lk.stop()


@pytest.fixture
def copter(link: MavLink) -> Iterator[Peer]:
    """ArduCopter at (1, 1); its first heartbeat makes the link know where to send."""
    addr = link.local_address
    assert addr is not None
    peer = Peer(addr[1], 1, 1)
    copter_heartbeat(peer)
    assert wait_until(lambda: link.state.heartbeats >= 1)
    yield peer
    peer.close()


def test_identity_two_heartbeats_onboard_controller_and_camera(link: MavLink, copter: Peer) -> None:
    seen: dict[int, Any] = {}
    deadline = time.monotonic() + 4.0
    while len(seen) < 2 and time.monotonic() < deadline:
        m = copter.recv("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() in (100, 191))
        seen[m.get_srcComponent()] = m
    assert seen[191].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert seen[100].type == mavlink.MAV_TYPE_CAMERA
    for m in seen.values():
        assert m.autopilot == mavlink.MAV_AUTOPILOT_INVALID
        assert m.get_header().mlen > 0 and m.get_msgbuf()[0] == 0xFD  # MAVLink 2 on the wire
    assert link.stats.messages_out >= 2


def test_state_mode_armed_attitude_and_heartbeat_age(link: MavLink, copter: Peer, clock: ManualClock) -> None:
    assert link.wait_for_vehicle(0.0) is True
    assert link.state.mode == "LOITER" and not link.state.armed
    assert link.state.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert link.state.vehicle_type == mavlink.MAV_TYPE_QUADROTOR
    assert link.state.t_heartbeat == 100.0
    clock.advance(2.5)
    assert link.state.heartbeat_age(clock.now()) == pytest.approx(2.5)

    copter_heartbeat(copter, GUIDED, armed=True)
    assert wait_until(lambda: link.state.heartbeats >= 2)
    s = link.state
    assert (s.mode, s.armed, s.t_heartbeat, s.system_id) == ("GUIDED", True, 102.5, 1)
    assert s.heartbeat_age(clock.now()) == 0.0

    copter.mav.attitude_send(1234, 0.1, -0.2, 1.5, 0.01, -0.02, 0.3)
    assert wait_until(lambda: link.state.t_attitude == 102.5)
    s = link.state
    assert (s.roll, s.pitch, s.yaw) == pytest.approx((0.1, -0.2, 1.5), rel=1e-6)
    assert (s.roll_rate, s.pitch_rate, s.yaw_rate) == pytest.approx((0.01, -0.02, 0.3), rel=1e-6)


def test_heartbeats_from_other_components_do_not_change_vehicle_state(link: MavLink, copter: Peer) -> None:
    gcs = Peer(link.local_address[1], 255, 190)  # type: ignore[index]
    try:
        got_ignored = threading.Event()
        link.on("ATTITUDE", lambda m: got_ignored.set())
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.mav.attitude_send(0, 1.0, 1.0, 1.0, 0, 0, 0)  # from another system: ignored
        got = threading.Event()
        link.on("STATUSTEXT", lambda m: got.set())
        copter.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"sentinel")
        assert got.wait(3.0)
        assert link.state.heartbeats == 1 and link.state.mode == "LOITER"
        assert got_ignored.is_set() and link.state.roll == 0.0
    finally:
        gcs.close()


def test_streams_requested_with_set_message_interval_on_first_heartbeat(clock: ManualClock) -> None:
    cfg = LinkConfig(url="udpin:127.0.0.1:0", stream_rates={"ATTITUDE": 20.0, "SYS_STATUS": 0.0})
    with MavLink(cfg, clock) as lk:
        peer = Peer(lk.local_address[1], 1, 1)  # type: ignore[index]
        try:
            copter_heartbeat(peer)
            got = {}
            for _ in range(2):
                m = peer.recv("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
                got[int(m.param1)] = m
            assert got[mavlink.MAVLINK_MSG_ID_ATTITUDE].param2 == pytest.approx(50000.0)
            assert got[mavlink.MAVLINK_MSG_ID_SYS_STATUS].param2 == -1.0  # 0 Hz = stop
            for m in got.values():
                assert (m.target_system, m.target_component) == (1, 1)
                assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
        finally:
            peer.close()


def test_velocity_yaw_rate_setpoint_encoding(link: MavLink, copter: Peer) -> None:
    link.send_setpoint(VelocityYawRate(vx=1.5, vy=-0.5, vz=0.25, yaw_rate=0.3))
    m = copter.recv("SET_POSITION_TARGET_LOCAL_NED")
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
    assert (m.target_system, m.target_component) == (1, 1)
    assert m.coordinate_frame == mavlink.MAV_FRAME_BODY_OFFSET_NED == 9
    assert m.type_mask == VELOCITY_YAWRATE_MASK == 0x5C7
    assert (m.vx, m.vy, m.vz, m.yaw_rate) == pytest.approx((1.5, -0.5, 0.25, 0.3), rel=1e-6)
    assert (m.x, m.y, m.z, m.afx, m.afy, m.afz, m.yaw) == (0, 0, 0, 0, 0, 0, 0)


def test_send_stop_is_explicit_zero_velocity_and_yaw_rate(link: MavLink, copter: Peer) -> None:
    link.send_stop()
    m = copter.recv("SET_POSITION_TARGET_LOCAL_NED")
    assert m.type_mask == 0x5C7 and m.coordinate_frame == 9
    assert (m.vx, m.vy, m.vz, m.yaw_rate) == (0.0, 0.0, 0.0, 0.0)


def test_attitude_setpoint_encoding(link: MavLink, copter: Peer) -> None:
    link.send_setpoint(AttitudeTarget(roll=0.1, pitch=-0.2, yaw_rate=0.4, thrust=0.6))
    m = copter.recv("SET_ATTITUDE_TARGET")
    assert (m.target_system, m.target_component, m.get_srcComponent()) == (1, 1, 191)
    assert m.type_mask == ATTITUDE_MASK == 0b011  # roll and pitch rates ignored, yaw rate used
    roll, pitch, yaw = quaternion.Quaternion(list(m.q)).euler  # pymavlink's own conversion
    assert (roll, pitch, yaw) == pytest.approx((0.1, -0.2, 0.0), abs=1e-6)
    assert m.body_yaw_rate == pytest.approx(0.4, rel=1e-6)
    assert (m.body_roll_rate, m.body_pitch_rate) == (0.0, 0.0)
    assert m.thrust == pytest.approx(0.6, rel=1e-6)


def test_gimbal_setpoint_encoding_keeps_nan_as_leave(link: MavLink, copter: Peer) -> None:
    link.send_setpoint(GimbalPitchYaw(pitch=-0.5, yaw=0.2))
    m = copter.recv("GIMBAL_MANAGER_SET_PITCHYAW")
    assert (m.target_system, m.target_component, m.get_srcComponent()) == (1, 1, 191)
    assert m.flags == mavlink.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | mavlink.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
    assert m.gimbal_device_id == 0
    assert (m.pitch, m.yaw) == pytest.approx((-0.5, 0.2), rel=1e-6)
    assert math.isnan(m.pitch_rate) and math.isnan(m.yaw_rate)


def test_non_finite_or_out_of_range_setpoint_is_refused_and_nothing_sent(link: MavLink, copter: Peer) -> None:
    with pytest.raises(LinkError, match="vx is nan"):
        link.send_setpoint(VelocityYawRate(float("nan"), 0, 0, 0))
    with pytest.raises(LinkError, match="thrust"):
        link.send_setpoint(AttitudeTarget(0, 0, 0, thrust=1.5))
    with pytest.raises(LinkError, match="not a setpoint"):
        link.send_setpoint("fly")  # type: ignore[arg-type]
    link.send_setpoint(VelocityYawRate(0.7, 0, 0, 0))
    m = copter.recv("SET_POSITION_TARGET_LOCAL_NED")
    assert m.vx == pytest.approx(0.7)  # the first setpoint on the wire is the valid one


def test_set_mode_waits_for_ack(link: MavLink, copter: Peer) -> None:
    with ThreadPoolExecutor(1) as ex:
        fut = ex.submit(link.set_mode, "guided", 3.0)
        cmd = copter.recv("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
        assert (cmd.target_system, cmd.target_component) == (1, 1)
        assert cmd.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and cmd.param2 == GUIDED
        copter.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
        copter_heartbeat(copter, GUIDED)  # ArduCopter's next heartbeat shows the new mode
        assert fut.result(timeout=4.0) is True
        assert link.state.mode == "GUIDED"  # set_mode returned only once the state agreed
        # an ACK whose heartbeat never comes still counts as accepted (after the timeout)
        fut = ex.submit(link.set_mode, "LOITER", 0.3)
        copter.recv("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE and m.param2 == LOITER)
        copter.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
        assert fut.result(timeout=4.0) is True and link.state.mode == "GUIDED"


def test_set_mode_refused_or_silent_returns_false(link: MavLink, copter: Peer) -> None:
    with ThreadPoolExecutor(1) as ex:
        fut = ex.submit(link.set_mode, "GUIDED", 3.0)
        copter.recv("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
        copter.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED, 0, 0, 1, 191)
        assert fut.result(timeout=4.0) is False
    assert link.set_mode("GUIDED", timeout=0.2) is False  # nobody answers
    with pytest.raises(LinkError, match="unknown ArduCopter mode 'WARP'"):
        link.set_mode("WARP")


def test_set_mode_confirmed_by_heartbeat_without_ack(link: MavLink, copter: Peer) -> None:
    with ThreadPoolExecutor(1) as ex:
        fut = ex.submit(link.set_mode, "GUIDED", 3.0)
        copter.recv("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
        copter_heartbeat(copter, GUIDED)
        assert fut.result(timeout=4.0) is True


def test_statustext_short_and_chunked(link: MavLink, copter: Peer) -> None:
    link.statustext("follow engaged", mavlink.MAV_SEVERITY_NOTICE)
    m = copter.recv("STATUSTEXT")
    assert (m.text, m.severity, m.get_srcComponent()) == ("follow engaged", mavlink.MAV_SEVERITY_NOTICE, 191)
    long = "target lost for 2.0 s, holding position and waiting for the ground station to reselect"
    link.statustext(long, mavlink.MAV_SEVERITY_WARNING)
    parts = [copter.recv("STATUSTEXT") for _ in range(2)]
    assert [p.chunk_seq for p in parts] == [0, 1] and parts[0].id == parts[1].id != 0
    assert "".join(p.text for p in parts) == long


def test_handler_map_subscribe_unsubscribe_and_faulty_handler(link: MavLink, copter: Peer) -> None:
    got: list[int] = []
    unsubscribe = link.on("GLOBAL_POSITION_INT", lambda m: got.append(m.relative_alt))

    def faulty(msg: Any) -> None:
        raise RuntimeError("handler bug")

    link.on("GLOBAL_POSITION_INT", faulty)  # raises: counted, logged, reader keeps going
    sentinel = threading.Event()
    link.on("SYSTEM_TIME", lambda m: sentinel.set())
    copter.mav.global_position_int_send(0, 0, 0, 0, 12000, 0, 0, 0, 0)
    assert wait_until(lambda: got == [12000])
    unsubscribe()
    copter.mav.global_position_int_send(0, 0, 0, 0, 13000, 0, 0, 0, 0)
    copter.mav.system_time_send(0, 0)
    assert sentinel.wait(3.0)  # arrives after the second GLOBAL_POSITION_INT
    assert got == [12000]
    assert link.stats.handler_errors == 2
    assert link.stats.messages_in >= 4


def test_on_bytes_sees_the_exact_packets_in_both_directions(link: MavLink, copter: Peer) -> None:
    seen: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def record(direction: str, data: bytes) -> None:
        with lock:
            seen.append((direction, data))

    def faulty(direction: str, data: bytes) -> None:
        raise RuntimeError("recorder bug")

    unsubscribe = link.on_bytes(record)
    link.on_bytes(faulty)  # raises on every packet: counted, logged, the link carries on
    link.send_setpoint(VelocityYawRate(vx=1.0, vy=0.0, vz=0.0, yaw_rate=-0.2))
    on_wire = copter.recv("SET_POSITION_TARGET_LOCAL_NED")
    sent_in = copter.mav.global_position_int_encode(0, 0, 0, 0, 4242, 0, 0, 0, 0)
    copter.mav.send(sent_in)
    assert wait_until(lambda: ("in", bytes(sent_in.get_msgbuf())) in seen)
    with lock:
        assert ("out", bytes(on_wire.get_msgbuf())) in seen  # what the copter received, byte for byte
        parser = mavlink.MAVLink(None)
        out_types = {parser.decode(bytearray(d)).get_type() for direction, d in seen if direction == "out"}
    assert "SET_POSITION_TARGET_LOCAL_NED" in out_types
    assert link.stats.handler_errors >= 2
    unsubscribe()
    link.send_stop()  # sent after unsubscribe() returned: not seen
    stop = copter.recv("SET_POSITION_TARGET_LOCAL_NED")
    with lock:
        assert ("out", bytes(stop.get_msgbuf())) not in seen


def test_stop_joins_threads_and_refuses_sends(clock: ManualClock) -> None:
    lk = MavLink(LinkConfig(url="udpin:127.0.0.1:0"), clock)
    lk.start()
    names = {t.name for t in threading.enumerate()}
    assert {"mavlink-reader", "mavlink-ticker"} <= names
    lk.stop()
    lk.stop()
    assert not any(t.name.startswith("mavlink-") and t.is_alive() for t in threading.enumerate())
    with pytest.raises(LinkError, match="not started"):
        lk.send_stop()


def test_real_clock_heartbeat_age_grows() -> None:
    clock = MonotonicClock()
    with MavLink(LinkConfig(url="udpin:127.0.0.1:0"), clock) as lk:
        peer = Peer(lk.local_address[1], 1, 1)  # type: ignore[index]
        try:
            copter_heartbeat(peer)
            assert wait_until(lambda: lk.state.heartbeats == 1)
            age0 = lk.state.heartbeat_age(clock.now())
            time.sleep(0.02)
            assert lk.state.heartbeat_age(clock.now()) > age0 >= 0
        finally:
            peer.close()


@pytest.mark.parametrize("kwargs, field", [
    ({"url": ""}, "url"),
    ({"system_id": 0}, "system_id"),
    ({"camera_component_id": 191}, "camera_component_id"),
    ({"heartbeat_hz": 0}, "heartbeat_hz"),
    ({"stream_rates": {"NOT_A_MESSAGE": 1.0}}, "NOT_A_MESSAGE"),
    ({"stream_rates": {"ATTITUDE": -1.0}}, "stream_rates.ATTITUDE"),
    ({"tracking_status_hz": float("nan")}, "tracking_status_hz"),
    ({"url": "udp://127.0.0.1:14550"}, "not a pymavlink connection string"),
    ({"url": "127.0.0.1:14550"}, "udpin:HOST:PORT"),
])
def test_link_config_rejects_bad_values_naming_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(LinkConfigError, match=field):
        LinkConfig(**kwargs)


def test_parse_url_serial_baud_suffix() -> None:
    assert parse_url("/dev/serial0:921600", 57600) == ("/dev/serial0", 921600)
    assert parse_url("/dev/ttyAMA0", 57600) == ("/dev/ttyAMA0", 57600)
    assert parse_url("udpin:0.0.0.0:14550", 57600) == ("udpin:0.0.0.0:14550", 57600)
    with pytest.raises(LinkConfigError):
        parse_url("/dev/serial0:fast", 57600)


def test_unopenable_serial_device_is_a_link_error(clock: ManualClock) -> None:
    lk = MavLink(LinkConfig(url="/dev/nonexistent-serial:115200"), clock)
    with pytest.raises(LinkError, match="nonexistent-serial"):
        lk.start()


def test_serial_link_without_pyserial_is_a_link_error_naming_it(clock: ManualClock,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """pymavlink imports pyserial only when a serial link opens: without it, a clear LinkError (no traceback)."""
    import sys

    monkeypatch.setitem(sys.modules, "serial", None)  # `import serial` now raises ImportError
    lk = MavLink(LinkConfig(url="/dev/ttyAMA0:921600"), clock)
    with pytest.raises(LinkError, match=r"'/dev/ttyAMA0:921600'.*serial links need pyserial"):
        lk.start()
    lk.stop()  # nothing was started: still safe


def test_euler_to_quaternion_matches_pymavlink() -> None:
    for r, p, y in [(0.0, 0.0, 0.0), (0.3, -0.2, 1.0), (-1.0, 0.5, -2.5)]:
        q = euler_to_quaternion(r, p, y)
        assert q == pytest.approx(tuple(quaternion.Quaternion([r, p, y]).q), abs=1e-12)


def test_tcp_client_link_reads_and_writes() -> None:
    port = free_port()
    server: Any = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=1, source_component=1)
    server.mav = mavlink.MAVLink(server, srcSystem=1, srcComponent=1)
    server.WIRE_PROTOCOL_VERSION = "2.0"
    server.first_byte = False
    try:
        with MavLink(LinkConfig(url=f"tcp:127.0.0.1:{port}"), ManualClock()) as lk:
            hb = None
            deadline = time.monotonic() + 4.0
            while hb is None and time.monotonic() < deadline:
                m = server.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
                if m is not None and m.get_srcComponent() == 191:
                    hb = m
            assert hb is not None and hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            server.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, 0)
            assert wait_until(lambda: lk.state.mode == "GUIDED")
    finally:
        server.close()


def test_udpout_link_reaches_a_listening_peer() -> None:
    listener: Any = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    listener.mav = mavlink.MAVLink(listener, srcSystem=1, srcComponent=1)
    listener.WIRE_PROTOCOL_VERSION = "2.0"
    listener.first_byte = False  # no pymavlink auto-switch (it would set MAVLINK20 for the whole process)
    port = listener.port.getsockname()[1]
    try:
        with MavLink(LinkConfig(url=f"udpout:127.0.0.1:{port}"), ManualClock()):
            m = None
            deadline = time.monotonic() + 4.0
            while m is None and time.monotonic() < deadline:
                m = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            assert m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() in (100, 191)
    finally:
        listener.close()


def test_probe_link_reports_vehicle_or_silence() -> None:
    quiet = MavLink(LinkConfig(url="udpin:127.0.0.1:0"), ManualClock())
    with quiet:
        assert quiet.wait_for_vehicle(0.05) is False
    silent = probe_link(LinkConfig(url="udpin:127.0.0.1:0"), ManualClock(), timeout=0.2)
    assert silent["ok"] is False and "no heartbeat" in silent["error"]
    bad = probe_link(LinkConfig(url="/dev/nonexistent-serial"), ManualClock(), timeout=0.2)
    assert bad["ok"] is False and "nonexistent-serial" in bad["error"]
    port = free_port()
    peer = Peer(port, 1, 1)  # sends to the probe's udpin port once it exists
    stop = threading.Event()

    def beat() -> None:
        while not stop.is_set():
            copter_heartbeat(peer, GUIDED, armed=True)
            stop.wait(0.05)

    t = threading.Thread(target=beat)
    t.start()
    try:
        report = probe_link(LinkConfig(url=f"udpin:127.0.0.1:{port}"), ManualClock(), timeout=3.0)
    finally:
        stop.set()
        t.join()
        peer.close()
    assert report["ok"] is True and report["mode"] == "GUIDED" and report["armed"] is True


def test_serial_link_over_a_pty() -> None:
    """A serial URL with a baud suffix, through a pseudo-terminal pair (needs pyserial, as on the Pi)."""
    pytest.importorskip("serial", reason="pyserial is needed for serial links (/dev/serial0)")
    import os
    import select

    master, slave = os.openpty()
    try:
        autopilot = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        with MavLink(LinkConfig(url=f"{os.ttyname(slave)}:921600"), ManualClock()) as lk:
            hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, 0, 3)
            os.write(master, hb.pack(autopilot))
            assert wait_until(lambda: lk.state.mode == "GUIDED")
            lk.send_stop()
            got: list[Any] = []
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and not any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                                                          for m in got):
                if select.select([master], [], [], 0.1)[0]:
                    got += autopilot.parse_buffer(os.read(master, 4096)) or []
            sp = next(m for m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
            assert sp.type_mask == 0x5C7 and (sp.vx, sp.yaw_rate) == (0.0, 0.0)
    finally:
        os.close(master)
        os.close(slave)


finite = st.floats(-20.0, 20.0, allow_nan=False, width=32)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(vx=finite, vy=finite, vz=finite, yaw_rate=finite)
def test_any_finite_velocity_setpoint_arrives_exactly(link: MavLink, copter: Peer, vx: float, vy: float, vz: float,
                                                      yaw_rate: float) -> None:
    link.send_setpoint(VelocityYawRate(vx, vy, vz, yaw_rate))
    m = copter.recv("SET_POSITION_TARGET_LOCAL_NED")
    assert (m.vx, m.vy, m.vz, m.yaw_rate) == (vx, vy, vz, yaw_rate)  # float32 in, float32 out
    assert m.type_mask == 0x5C7 and m.coordinate_frame == 9
