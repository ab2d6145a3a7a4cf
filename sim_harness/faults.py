"""Faults a scenario can inject into the closed loop, each undone on time by `tick()`.

The faults act on the two simulated ends only (the mock vehicle and the camera), never on the app:
the app must notice them the way it would in flight, through stale frames, a silent link, or the
autopilot's heartbeat reporting another mode or a disarmed vehicle.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from drivers.clock import Clock
from sim_harness.cameras import ClockedCamera
from sim_harness.mock_vehicle import MockVehicle

log = logging.getLogger(__name__)


class FaultInjector:
    """Schedules faults on the injected clock; call `tick()` once per harness step to end them on time."""

    def __init__(self, vehicle: MockVehicle, camera: ClockedCamera, clock: Clock) -> None:
        self.vehicle = vehicle
        self.camera = camera
        self.clock = clock
        self._pending: list[tuple[float, str, Callable[[], None]]] = []

    def tick(self) -> list[str]:
        """Undo the faults whose time is up; returns what was undone."""
        now = self.clock.now()
        due = [p for p in self._pending if p[0] <= now + 1e-9]
        for item in due:
            self._pending.remove(item)
            item[2]()
            log.info("fault over: %s", item[1])
        return [d[1] for d in due]

    def _later(self, duration: float, what: str, undo: Callable[[], None]) -> None:
        self._pending.append((self.clock.now() + duration, what, undo))

    def link_drop(self, duration: float) -> str:
        """The radio/serial link goes silent both ways for `duration` s."""
        self.vehicle.set_link_down(True)
        self._later(duration, "link back", lambda: self.vehicle.set_link_down(False))
        return f"link down {duration:g} s"

    def reboot(self, silent: float) -> str:
        """The autopilot restarts: disarmed, initial mode, default streams; nothing heard for `silent` s."""
        self.vehicle.reboot()
        self.vehicle.set_link_down(True)
        self._later(silent, "autopilot back after reboot", lambda: self.vehicle.set_link_down(False))
        return f"autopilot reboot, silent {silent:g} s"

    def pilot_mode(self, mode: str) -> str:
        """The pilot flips the RC mode switch (always wins over the companion computer)."""
        self.vehicle.pilot_set_mode(mode)
        return f"pilot: {mode}"

    def camera_freeze(self, duration: float) -> str:
        self.camera.freeze(self.clock.now(), duration)
        return f"camera frozen {duration:g} s"

    def camera_drop(self, duration: float, every: int = 2) -> str:
        self.camera.drop(self.clock.now(), duration, every)
        return f"camera keeps 1 of {every} frames for {duration:g} s"
