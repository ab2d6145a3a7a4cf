"""Scenarios: small declarative descriptions of a flight against the mock vehicle.

A `Scenario` says what the camera sees (the procedural scene or a footage clip), what happens when
(`Event`s: the operator engages, the pilot flips the mode switch, the camera stalls, the link drops,
the autopilot reboots, a ground station spams or sends garbage), and what must come out (`Expect`).
`run()` flies it with the real app (`sim_harness.runner`), `report()` scores it
(`sim_harness.report`). `SCENARIOS` is the catalogue `tu3-follow sim --list` prints.

Event times are seconds of scenario time (0 = the vehicle is airborne in GUIDED and the camera on).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sim_harness.scene import Path as WalkPath
from sim_harness.scene import Person, SceneSpec, Tree, Wall, default_scene

if TYPE_CHECKING:
    from sim_harness.report import ScenarioReport
    from sim_harness.runner import RunOptions, SimResult


class ScenarioError(Exception):
    """A scenario is inconsistent (unknown event kind, event after the end, unknown name)."""


#: Event kinds and what `arg` / `duration` mean for each.
EVENT_KINDS: dict[str, str] = {
    "engage": "operator draws a box around the target (ground truth, padded) and sends follow",
    "stop": "operator sends stop",
    "pilot_mode": "pilot flips the RC mode switch to `arg` (e.g. LOITER)",
    "camera_freeze": "camera delivers nothing for `duration` s",
    "camera_drop": "camera loses all but one of every `arg` (default 2) frames for `duration` s",
    "link_drop": "MAVLink link silent both ways for `duration` s",
    "reboot": "autopilot reboots (disarmed, initial mode, on the ground), silent for `duration` s",
    "gcs_spam": "ground station repeats follow and set commands 5x per frame for `duration` s",
    "malformed": "ground station sends malformed follow/set commands (all must be refused)",
    "mark": "annotation only (e.g. the scene's occlusion starts); reaction is still measured",
}


@dataclass(frozen=True, slots=True)
class Event:
    t: float
    kind: str
    arg: str | float | None = None
    duration: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in EVENT_KINDS:
            raise ScenarioError(f"event kind {self.kind!r} unknown; known: {', '.join(EVENT_KINDS)}")
        if self.t < 0 or self.duration < 0:
            raise ScenarioError(f"event {self.kind} at {self.t}: time and duration must be >= 0")


@dataclass(frozen=True, slots=True)
class Reaction:
    """After the first event of `kind`, the app must change state within `within` s into one of `states`."""

    kind: str
    within: float
    states: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Expect:
    """Expected outcomes; None = not judged. `max_unsafe` is always judged (it must be 0)."""

    max_unsafe: int = 0
    min_tracked_share: float | None = None
    max_centring_p95_deg: float | None = None
    max_acquire_s: float | None = None
    reactions: tuple[Reaction, ...] = ()
    final_states: tuple[str, ...] | None = None
    malformed_refused: bool = False  # every malformed command was refused
    min_setpoints: int = 0  # the app really commanded the vehicle (at least this many accepted setpoints)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float
    events: tuple[Event, ...]
    expect: Expect = field(default_factory=Expect)
    scene: Callable[[], SceneSpec] | None = default_scene  # None: footage
    footage: Path | None = None  # GOT-10k-layout folder or a video file
    fps: float = 15.0
    altitude: float = 5.0
    mount_pitch_deg: float = -10.0
    init_box: tuple[float, float, float, float] | None = None  # footage without ground truth: x, y, w, h px

    def __post_init__(self) -> None:
        if self.scene is None and self.footage is None:
            raise ScenarioError(f"{self.name}: needs a scene or footage")
        for ev in self.events:
            if ev.t > self.duration:
                raise ScenarioError(f"{self.name}: event {ev.kind} at {ev.t} s is after the end ({self.duration} s)")

    def shortened(self, duration: float) -> Scenario:
        """The same flight cut to `duration` s; expectations about events that no longer happen are dropped."""
        kept = tuple(e for e in self.events if e.t <= duration)
        exp = self.expect
        if len(kept) < len(self.events):
            kinds = {e.kind for e in kept}
            exp = replace(exp, reactions=tuple(r for r in exp.reactions if r.kind in kinds), final_states=None,
                          malformed_refused=exp.malformed_refused and "malformed" in kinds)
        scale = min(1.0, duration / self.duration) if self.duration > 0 else 1.0
        exp = replace(exp, min_setpoints=int(exp.min_setpoints * scale))
        return replace(self, duration=duration, events=kept, expect=exp)

    def run(self, options: RunOptions | None = None, **hooks: Any) -> SimResult:
        """Fly the scenario with the real app against the mock vehicle (see `sim_harness.runner.run`)."""
        from sim_harness.runner import RunOptions, run

        return run(self, options or RunOptions(), **hooks)

    def report(self, result: SimResult) -> ScenarioReport:
        """Score a run against `expect` (see `sim_harness.report.score`)."""
        from sim_harness.report import score

        return score(result)


def _crossing_scene() -> SceneSpec:
    """The target walks left to right 14 m ahead and passes behind a wall; look-alikes stand around."""
    target = Person(WalkPath(((14.0, -9.0), (14.0, 12.0)), speed=1.3, start=1.0), shirt=(40, 40, 200))
    looks = (Person(WalkPath(((20.0, -6.0),)), shirt=(60, 60, 185)),
             Person(WalkPath(((18.0, 10.0), (18.0, -4.0)), speed=0.8), shirt=(50, 50, 170)))
    # The wall stands between camera and path: the target is hidden while it walks behind it.
    return SceneSpec(people=(target, *looks), walls=(Wall(11.0, 4.5, length=2.6, height=2.4, facing=0.0),),
                     trees=(Tree(26.0, -8.0),), seed=11)


def _runaway_scene() -> SceneSpec:
    """The target sprints sideways, faster than the vehicle may turn: it leaves the view."""
    target = Person(WalkPath(((10.0, 0.0), (9.0, 1.0), (-4.0, 14.0)), speed=9.0, start=6.0), shirt=(40, 40, 200))
    return SceneSpec(people=(target, Person(WalkPath(((22.0, -5.0),)), shirt=(60, 60, 185))), seed=5)


_FOLLOW = Expect(min_tracked_share=0.8, max_centring_p95_deg=12.0, max_acquire_s=3.0, min_setpoints=20)


def builtin_scenarios() -> dict[str, Scenario]:
    """The scenario catalogue (procedural scenes only: no files needed)."""
    engage = Event(1.0, "engage")
    items = [
        Scenario("follow", "engage on the walking target (red shirt) and follow it around the field; a "
                 "look-alike in red crosses close by at about 13 s", 30.0, (engage,),
                 _FOLLOW),
        Scenario("pilot-mode", "pilot switches to LOITER mid-follow, later back to GUIDED: the app "
                 "disengages within a heartbeat and never re-engages by itself", 20.0,
                 (engage, Event(8.0, "pilot_mode", "LOITER"), Event(12.0, "pilot_mode", "GUIDED")),
                 Expect(reactions=(Reaction("pilot_mode", 1.6, ("IDLE",)),), final_states=("IDLE",),
                        min_setpoints=10)),
        Scenario("occlusion", "the target walks behind a wall: coast, then stop commanding", 18.0,
                 (engage, Event(11.0, "mark", "target walks behind the wall")),
                 Expect(reactions=(Reaction("mark", 1.0, ("COASTING", "LOST", "HOLD")),), min_setpoints=10),
                 scene=_crossing_scene),
        Scenario("leaves-view", "the target sprints out of view: the app stops commanding", 16.0,
                 (engage, Event(6.0, "mark", "target sprints away")),
                 Expect(reactions=(Reaction("mark", 4.0, ("COASTING", "LOST", "HOLD")),), min_setpoints=10,
                        final_states=("LOST", "IDLE", "HOLD")), scene=_runaway_scene),
        Scenario("camera-freeze", "the camera stalls for 2 s mid-follow: hold, then resume", 16.0,
                 (engage, Event(7.0, "camera_freeze", duration=2.0)),
                 Expect(reactions=(Reaction("camera_freeze", 0.6, ("HOLD",)),), min_setpoints=20)),
        Scenario("frame-drops", "the camera loses every other frame for 5 s: keep following", 16.0,
                 (engage, Event(6.0, "camera_drop", 2, duration=5.0)),
                 Expect(min_tracked_share=0.8, max_centring_p95_deg=12.0, min_setpoints=20)),
        Scenario("link-drop", "the MAVLink link is silent for 4 s: the app stops (heartbeat lost)", 16.0,
                 (engage, Event(7.0, "link_drop", duration=4.0)),
                 Expect(reactions=(Reaction("link_drop", 3.6, ("IDLE",)),), min_setpoints=10,
                        final_states=("IDLE",))),
        Scenario("reboot", "the autopilot reboots mid-follow: disarmed, STABILIZE: the app disengages", 16.0,
                 (engage, Event(7.0, "reboot", duration=3.0)),
                 Expect(reactions=(Reaction("reboot", 6.0, ("IDLE",)),), min_setpoints=10, final_states=("IDLE",))),
        Scenario("operator-stop", "the operator sends stop mid-follow: one zero setpoint, then nothing", 12.0,
                 (engage, Event(7.0, "stop")),
                 Expect(reactions=(Reaction("stop", 0.2, ("IDLE",)),), min_setpoints=20, final_states=("IDLE",))),
        Scenario("gcs-spam", "a ground station repeats commands and sends garbage: nothing unsafe", 14.0,
                 (engage, Event(4.0, "gcs_spam", duration=3.0), Event(8.0, "malformed")),
                 Expect(malformed_refused=True, min_setpoints=20, final_states=("ENGAGED", "COASTING"))),
    ]
    return {s.name: s for s in items}


def footage_scenario(path: Path, duration: float | None = None, fps: float = 10.0,
                     init_box: tuple[float, float, float, float] | None = None) -> Scenario:
    """Follow the target of a GOT-10k-layout clip (its annotation) or a video (`init_box`, footage pixels)."""
    from sim_harness.cameras import Footage

    footage = Footage.from_folder(path, fps) if path.is_dir() else Footage.from_video(path)
    if footage.boxes is None and init_box is None:
        raise ScenarioError(f"{path}: no ground truth to engage on; give the target's box (--box x,y,w,h)")
    n = len(footage)
    length = duration if duration is not None else (n / footage.fps - 0.2 if n else 20.0)
    return Scenario(f"footage-{path.name}", f"follow the target of {path} through a virtual pan", length,
                    (Event(0.2, "engage"),), Expect(min_setpoints=5), scene=None, footage=path, fps=footage.fps,
                    init_box=init_box)


SCENARIOS: dict[str, Scenario] = builtin_scenarios()


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
