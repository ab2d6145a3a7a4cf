"""A real third-party MAVLink client (mavsdk 4.x, the ctypes binding to libmavsdk) accepts the mock ArduCopter.

mavsdk discovers the autopilot, reads telemetry, arms, takes off (it switches to GUIDED itself) and
flies an offboard body velocity + yaw rate; the mock's own state must change accordingly. The mock
runs in real time here (mavsdk has its own threads and clock), so assertions allow for lag.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from loopback import wait_until

from drivers.clock import MonotonicClock
from sim_harness.mock_vehicle import MockVehicle, MockVehicleConfig

try:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed
    from mavsdk.plugins.telemetry import Telemetry
except (ImportError, OSError) as exc:  # no wheel for this platform, or libcmavsdk.so will not load
    pytest.skip(f"mavsdk cannot load here: {exc}", allow_module_level=True)


def wait_for(predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
    """`loopback.wait_until` with room for MAVSDK's slower telemetry updates."""
    return wait_until(predicate, timeout, poll=0.05)


@pytest.fixture
def connected() -> Iterator[tuple[MockVehicle, Any]]:
    vehicle = MockVehicle(MockVehicleConfig(), MonotonicClock())
    vehicle.start()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpout://127.0.0.1:{vehicle.port}")
        system = sdk.first_autopilot(10.0)
        assert system is not None, "mavsdk did not discover the mock autopilot"
        yield vehicle, system
    finally:
        sdk.destroy()
        vehicle.stop()


@pytest.mark.timeout(60)
def test_mavsdk_arms_takes_off_and_flies_offboard(connected: tuple[MockVehicle, Any]) -> None:
    vehicle, system = connected
    assert system.has_autopilot()
    telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

    # Telemetry: position from GLOBAL_POSITION_INT at the mock's home, health from SYS_STATUS.
    assert wait_for(lambda: telemetry.health().is_armable)
    # Health and position arrive in different messages: under load SYS_STATUS can be in before the
    # first GLOBAL_POSITION_INT, and MAVSDK reports a position never received as NaN.
    assert wait_for(lambda: math.isfinite(telemetry.position().latitude_deg)), "no position from the mock"
    pos = telemetry.position()
    assert pos.latitude_deg == pytest.approx(vehicle.config.home_lat, abs=1e-6)
    assert pos.longitude_deg == pytest.approx(vehicle.config.home_lon, abs=1e-6)
    assert not telemetry.armed()

    action.set_takeoff_altitude(5.0)
    action.arm()
    assert wait_for(lambda: telemetry.armed())
    assert vehicle.snapshot().armed
    action.takeoff()
    assert vehicle.snapshot().mode == "GUIDED"  # mavsdk switched ArduCopter to GUIDED for the takeoff
    assert wait_for(lambda: vehicle.snapshot().body.altitude > 4.8)
    assert wait_for(lambda: telemetry.position().relative_altitude_m > 4.5)
    assert telemetry.in_air()

    yaw0 = vehicle.snapshot().body.yaw
    offboard.set_velocity_body(VelocityBodyYawspeed(0.5, 0.0, 0.0, 30.0))
    offboard.start()
    assert wait_for(lambda: abs(vehicle.snapshot().body.yaw_rate - math.radians(30)) < 0.02, timeout=5.0)
    time.sleep(1.0)
    snap = vehicle.snapshot()
    assert math.hypot(snap.body.vn, snap.body.ve) == pytest.approx(0.5, abs=0.1)
    assert (snap.body.yaw - yaw0) % (2 * math.pi) > 0.5
    received = [r for r in vehicle.setpoints if r.accepted]
    assert received, "no offboard setpoint reached the mock"
    last = received[-1]
    assert last.msg_type == "SET_POSITION_TARGET_LOCAL_NED" and last.mode == "GUIDED" and last.armed
    assert last.fields["vx"] == pytest.approx(0.5) and last.fields["yaw_rate"] == pytest.approx(math.radians(30))
    # Attitude telemetry follows the mock's yaw.
    euler = telemetry.attitude_euler()
    assert math.radians(euler.yaw_deg) % (2 * math.pi) == pytest.approx(
        vehicle.snapshot().body.yaw % (2 * math.pi), abs=0.3)

    # FACTS.md: offboard.stop() on ArduCopter switches to BRAKE; the vehicle stops turning.
    offboard.stop()
    assert wait_for(lambda: vehicle.snapshot().mode == "BRAKE", timeout=5.0)
    assert wait_for(lambda: abs(vehicle.snapshot().body.yaw_rate) < 0.05, timeout=5.0)
