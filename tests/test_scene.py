"""The procedural scene and the closed-loop cameras: geometry, exact ground truth, determinism, faults."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.clock import ManualClock
from sim_harness.cameras import Footage, FootageCamera, ProceduralCamera
from sim_harness.scene import CameraModel, Person, Pose, SceneRenderer, SceneSpec, Wall, default_scene
from sim_harness.scene import Path as WalkPath

CAM = CameraModel(320, 240, 65.0, -10.0)
POSE = Pose(down=-5.0)


def lone_target(north: float = 14.0, east: float = 0.0, walls: tuple[Wall, ...] = ()) -> SceneSpec:
    return SceneSpec(people=(Person(WalkPath(((north, east),))),), walls=walls, seed=3, ground_size=100.0)


def test_same_inputs_same_image() -> None:
    a = SceneRenderer(default_scene(), CAM)
    b = SceneRenderer(default_scene(), CAM)
    img1, t1 = a.render(Pose(down=-5.0, yaw=0.2, pitch=-0.05, roll=0.02), 7.5)
    img2, t2 = b.render(Pose(down=-5.0, yaw=0.2, pitch=-0.05, roll=0.02), 7.5)
    img3, _ = a.render(Pose(down=-5.0, yaw=0.2, pitch=-0.05, roll=0.02), 7.5)
    assert np.array_equal(img1, img2) and np.array_equal(img1, img3) and t1 == t2
    img4, _ = a.render(Pose(down=-5.0, yaw=0.25), 7.5)
    assert not np.array_equal(img1, img4)


def test_truth_box_is_where_the_target_was_drawn() -> None:
    with_target = SceneRenderer(lone_target(), CAM)
    without = SceneRenderer(lone_target(north=-30.0), CAM)  # behind the camera: not drawn
    img, truth = with_target.render(POSE, 0.0)
    empty, none_truth = without.render(POSE, 0.0)
    assert not none_truth.present and none_truth.box is None
    ys, xs = np.nonzero(np.any(img != empty, axis=2))
    drawn = (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
    assert truth.present and truth.visible == pytest.approx(1.0)
    assert truth.box is not None
    assert np.allclose(truth.box, drawn, atol=0.5)
    # A 1.75 m person at ~14 m: its height in pixels follows the pinhole model.
    expected_h = 1.75 * CAM.focal / 14.0
    assert truth.box[3] == pytest.approx(expected_h, rel=0.15)
    assert truth.distance == pytest.approx(math.dist((0, 0, -5.0), (14.0, 0, -0.875)), rel=1e-6)


def test_yaw_and_pitch_move_the_target_as_a_pinhole_camera_would() -> None:
    level = CameraModel(320, 240, 65.0, 0.0)  # with a tilted mount a yaw turn is not a pure image shift
    r = SceneRenderer(lone_target(), level)
    _, t0 = r.render(POSE, 0.0)
    _, right = r.render(dataclasses.replace(POSE, yaw=math.radians(10)), 0.0)
    assert abs(t0.bearing) < math.radians(0.5)
    # Turning right by 10 degrees puts the target 10 degrees left of the axis.
    assert right.bearing == pytest.approx(-math.radians(10), abs=math.radians(0.5))
    assert t0.box is not None and right.box is not None
    shift = (t0.box[0] + t0.box[2] / 2) - (right.box[0] + right.box[2] / 2)
    assert shift == pytest.approx(level.focal * math.tan(math.radians(10)), rel=0.1)
    # Nose down (negative pitch) tilts the camera down: the target rises in the image.
    _, down = r.render(dataclasses.replace(POSE, pitch=math.radians(-8)), 0.0)
    assert down.elevation == pytest.approx(t0.elevation + math.radians(8), abs=math.radians(0.5))
    # Out of view.
    _, away = r.render(dataclasses.replace(POSE, yaw=math.radians(90)), 0.0)
    assert not away.present and away.box is None


def test_occluder_hides_the_target() -> None:
    hidden = SceneRenderer(lone_target(walls=(Wall(8.0, 0.0, length=3.0, height=4.0),)), CAM)
    beside = SceneRenderer(lone_target(walls=(Wall(8.0, 6.0, length=3.0, height=4.0),)), CAM)
    _, th = hidden.render(POSE, 0.0)
    _, tb = beside.render(POSE, 0.0)
    assert th.visible < 0.05 and not th.present
    assert tb.visible == pytest.approx(1.0) and tb.present


def test_sky_above_the_horizon_only() -> None:
    r = SceneRenderer(lone_target(), CAM)
    level, _ = r.render(Pose(down=-5.0), 0.0)
    steep, _ = r.render(Pose(down=-5.0, pitch=math.radians(-60)), 0.0)
    sky_bgr = level[0, CAM.width // 2].astype(int)
    assert sky_bgr[0] > sky_bgr[2]  # blue sky at the top of a level view
    assert not np.all(np.abs(steep[0].astype(int) - sky_bgr).sum(axis=1) < 10)  # all ground looking down


def test_walk_path() -> None:
    p = WalkPath(((0.0, 0.0), (10.0, 0.0)), speed=2.0, start=1.0)
    assert p.at(0.0)[:2] == (0.0, 0.0)
    assert p.at(3.0)[:2] == pytest.approx((4.0, 0.0))
    assert p.at(100.0)[:2] == (10.0, 0.0)
    assert p.walking(3.0) and not p.walking(100.0)


def test_procedural_camera_pacing_and_faults() -> None:
    clock = ManualClock(50.0)
    cam = ProceduralCamera(SceneRenderer(lone_target(), CAM), lambda: POSE, clock, fps=10.0)
    cam.open()
    first = cam.read()
    assert first is not None and first.t_capture == 50.0 and first.image.shape == (240, 320, 3)
    assert cam.read() is None  # no time has passed
    clock.advance(0.1)
    second = cam.read()
    assert second is not None and second.seq == first.seq + 1
    assert cam.truths[second.seq].target.present
    cam.freeze(clock.now() + 0.05, 0.5)
    got = []
    for _ in range(10):
        clock.advance(0.1)
        got.append(cam.read() is not None)
    assert got == [False] * 5 + [True] * 5
    cam.drop(clock.now() + 0.05, 1.0, every=2)
    got = []
    for _ in range(10):
        clock.advance(0.1)
        got.append(cam.read() is not None)
    assert sum(got) == 5 and cam.stats.dropped == 10


def _write_clip(folder: Path, n: int = 5) -> None:
    folder.mkdir()
    lines = []
    for i in range(n):
        img = np.full((200, 300, 3), 90, np.uint8)
        x = 100 + 5 * i
        cv2.rectangle(img, (x, 80), (x + 30, 140), (0, 0, 255), -1)
        cv2.imwrite(str(folder / f"{i + 1:08d}.jpg"), img)
        lines.append(f"{x},80,31,61")
    (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")


def test_footage_camera_virtual_pan(tmp_path: Path) -> None:
    _write_clip(tmp_path / "clip")
    footage = Footage.from_folder(tmp_path / "clip", fps=10.0)
    clock = ManualClock(0.0)
    yaw = [0.0]
    cam = FootageCamera(footage, lambda: Pose(yaw=yaw[0]), clock, hfov_deg=60.0, view=0.6)
    cam.open()
    f0 = cam.read()
    assert f0 is not None and f0.image.shape == (120, 180, 3)
    t0 = cam.truths[f0.seq].target
    assert t0.box is not None
    assert t0.box[0] == pytest.approx(100 - 60.0)  # the window starts at (300-180)/2 = 60
    clock.advance(0.1)
    yaw[0] = math.radians(5)
    f1 = cam.read()
    assert f1 is not None
    t1 = cam.truths[f1.seq].target
    assert cam.model is not None and t1.box is not None
    # Frame 2 moved the target 5 px right; the pan moved the window focal*tan(5 deg) right.
    assert t1.box[0] == pytest.approx(105 - 60.0 - cam.model.focal * math.tan(math.radians(5)), abs=1e-6)
    # The rendered view really shows the red target where the truth says.
    x, y, w, h = (int(round(v)) for v in t1.box)
    patch = f1.image[y + 2:y + h - 2, x + 2:x + w - 2]
    assert patch[..., 2].mean() > 200 and patch[..., 0].mean() < 60
    for _ in range(10):
        clock.advance(0.1)
        cam.read()
    assert cam.read() is None  # the clip has ended


def test_footage_from_a_video_file(tmp_path: Path) -> None:
    _write_clip(tmp_path / "clip", n=8)
    frames = sorted((tmp_path / "clip").glob("*.jpg"))
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (300, 200))
    for f in frames:
        img = cv2.imread(str(f))
        assert img is not None
        writer.write(img)
    writer.release()
    footage = Footage.from_video(video)
    assert footage.boxes is None and footage.fps == pytest.approx(10.0) and len(footage) == 8
    clock = ManualClock(0.0)
    cam = FootageCamera(footage, lambda: Pose(), clock, view=0.6)
    cam.open()
    seen = 0
    while (frame := cam.read()) is not None or seen == 0:
        if frame is not None:
            seen += 1
            assert frame.image.shape == (120, 180, 3)
        clock.advance(0.1)
    cam.close()
    assert seen == 8
    assert cam.to_view((100.0, 80.0, 31.0, 61.0)) == (40.0, 40.0, 31.0, 61.0)
