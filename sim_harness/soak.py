"""`tu3-follow soak`: the real `tu3-follow run` service on footage against the mock vehicle, measured.

A benchmark, not a test: it runs the service exactly as systemd does (a child process, its default
`udpin:` MAVLink link, zenoh telemetry on loopback, the flight recorder on) with the mock ArduCopter at
the other end of the UDP link (the mock sends to the app: `MockVehicleConfig(url="udpout:...")`), in
GUIDED at 10 m. Once the service is up it engages on the ground-truth box of the frame the service is
showing, through the path QGroundControl uses (MAV_CMD_CAMERA_TRACK_RECTANGLE forwarded by the autopilot to the app's camera
component), follows for `--seconds`, then stops it with SIGTERM, and reports as JSON:

- RSS of the service: while idle (before engage), the peak (VmHWM) and at the end, MB (10^6 bytes);
- capture -> record latency (`CycleRecord.latency`, from the recorded cycles.jsonl), p50 / p99, ms;
- setpoints per second the mock received while the app was following (its own clock; an operator
  re-selects the car from the ground truth whenever the app stopped commanding for 2 s);
- the pipeline cycle jitter: |interval - 1/fps| between consecutive frames, p50 / p99 / max, ms;
- the latency budget (issue 24): p50 / p99 / max ms per stage of the follow loop, capture -> read ->
  tracked -> decided -> sent -> each record sink, wall and the pipeline thread's CPU time (the service's
  `--latency-json`, app/latency.py), plus capture -> zenoh received measured here from the track
  messages a ground station gets; printed as a Markdown table (`--matrix`: recorder off/on x video
  off/on, one column each). The engage picks the ground-truth box of the frame the track messages
  say the service shows, so it works without the recorder too.

Footage: ../shared/data/sot/car16_2 when present (looped), else frames of the project's procedural
scene rendered once into a GOT-10k-layout folder. `--breakdown` also measures where the RSS goes, one
import or allocation at a time, in fresh interpreters (`memory_breakdown`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
TRACK_RECTANGLE = 2005  # MAV_CMD_CAMERA_TRACK_RECTANGLE


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=60.0, help="how long to follow, s (default 60)")
    parser.add_argument("--footage", default=None,
                        help="GOT-10k folder or video (default ../shared/data/sot/car16_2, else the procedural scene)")
    parser.add_argument("--shared", default=str(REPO.parent / "shared"), help="the shared data folder")
    parser.add_argument("--fps", type=float, default=10.0, help="camera rate, frames/s (default 10)")
    parser.add_argument("--tracker", default="bobby2", help="tracker.name of the service (default bobby2)")
    parser.add_argument("--config", default=None,
                        help="a TOML config the service starts from (the soak sets camera, link, tracker and "
                             "recorder keys over it)")
    parser.add_argument("--breakdown", action="store_true", help="also measure where the RSS goes, step by step")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the report here as well")
    parser.add_argument("--service-repo", default=str(REPO), metavar="DIR",
                        help="run the service from this checkout (e.g. an older commit, for a before/after)")
    parser.add_argument("--no-recorder", action="store_true", help="run the service without the flight recorder")
    parser.add_argument("--video", action="store_true", help="with the QGroundControl video stream on (to loopback)")
    parser.add_argument("--matrix", action="store_true",
                        help="four soaks of --seconds each: recorder off/on x video off/on, one latency table")


def run(args: argparse.Namespace) -> int:
    variants = ([(False, False), (True, False), (False, True), (True, True)] if args.matrix
                else [(not args.no_recorder, args.video)])
    reports = []
    for recorder, video in variants:
        reports.append(soak(seconds=args.seconds, footage=args.footage, shared=Path(args.shared), fps=args.fps,
                            tracker=args.tracker, config=args.config, service_repo=Path(args.service_repo),
                            recorder=recorder, video=video))
    report: dict[str, Any] = reports[0] if len(reports) == 1 else {"runs": reports}
    if args.breakdown:
        report["breakdown_mb"] = memory_breakdown()
    text = json.dumps(report, indent=1)
    print(text)
    print(latency_table(reports))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return 0 if all(r.get("engaged") for r in reports) else 1


#: The table's rows, in the follow loop's order (app/latency.py; the last is measured by the soak).
TABLE_STAGES = ("capture->read", "read->tracked", "tracked->decided", "decided->sent", "sink FlightRecorder",
                "sink VideoStream", "sink Telemetry", "capture->sent", "capture->published",
                "capture->zenoh received (soak)", "cpu read->tracked", "cpu tracked->decided", "cpu decided->sent",
                "cpu sinks", "cpu read->sent")


def latency_table(reports: list[dict[str, Any]]) -> str:
    """A Markdown table: one row per stage, one column per run (p50 / p99 / max ms)."""
    head = ["stage (ms, p50 / p99 / max)"] + [
        f"recorder {'on' if r.get('recorder') else 'off'}, video {'on' if r.get('video') else 'off'}" for r in reports]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for stage in TABLE_STAGES:
        cells = []
        for r in reports:
            st = (r.get("stages_ms") or {}).get(stage)
            cells.append("-" if st is None else f"{st['p50']:.1f} / {st['p99']:.1f} / {st['max']:.1f}")
        if any(c != "-" for c in cells):
            lines.append(f"| {stage} | " + " | ".join(cells) + " |")
    frames = [str((r.get("stages_ms") or {}).get("capture->sent", {}).get("n", 0)) for r in reports]
    lines.append("| frames that sent a setpoint | " + " | ".join(frames) + " |")
    rates = [str(r.get("setpoints_per_s_following")) for r in reports]
    lines.append("| setpoints/s while following | " + " | ".join(rates) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------- footage
def pick_footage(footage: str | None, shared: Path, work: Path, fps: float) -> tuple[Path, str]:
    """The folder (or video) the service plays, and what it is."""
    if footage:
        return Path(footage), str(footage)
    clip = shared / "data" / "sot" / "car16_2"
    if (clip / "groundtruth.txt").exists():
        return clip, "car16_2 (../shared/data/sot)"
    return render_procedural(work / "procedural", frames=int(20 * fps), fps=fps), "procedural scene (sim_harness.scene)"


def render_procedural(folder: Path, frames: int, fps: float) -> Path:
    """The demo scene seen from a camera hovering 5 m up: a GOT-10k folder with groundtruth.txt."""
    import cv2

    from sim_harness.scene import CameraModel, Pose, SceneRenderer, default_scene

    folder.mkdir(parents=True, exist_ok=True)
    renderer = SceneRenderer(default_scene(), CameraModel(640, 480, 65.0, -10.0))
    lines = []
    for k in range(frames):
        img, truth = renderer.render(Pose(down=-5.0), k / fps)
        cv2.imwrite(str(folder / f"{k + 1:08d}.jpg"), img)
        box = truth.box if truth.present and truth.box is not None else (math.nan,) * 4
        lines.append(",".join(f"{v:.2f}" for v in box))
    (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    return folder


def ground_truth(footage: Path) -> tuple[list[tuple[float, float, float, float] | None], tuple[int, int]]:
    """Every frame's ground-truth box (x, y, w, h px; None where absent) and the frame size."""
    import cv2

    boxes: list[tuple[float, float, float, float] | None] = []
    for line in (footage / "groundtruth.txt").read_text().splitlines():
        v = [float(x) for x in line.replace("\t", ",").split(",")[:4]]
        boxes.append(None if len(v) < 4 or not all(math.isfinite(x) for x in v) or v[2] <= 0 or v[3] <= 0
                     else (v[0], v[1], v[2], v[3]))
    first = sorted(p for p in footage.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))[0]
    img = cv2.imread(str(first))
    if img is None:
        raise SystemExit(f"tu3-follow soak: {first}: not an image OpenCV can read")
    h, w = img.shape[:2]
    return boxes, (w, h)


class TrackWatch:
    """The service's zenoh track messages, as a ground station gets them: the newest frame's seq (what
    the soak engages on) and capture -> received latency (the message's `t - latency` is the capture
    time on the service's monotonic clock, which this process shares)."""

    def __init__(self, endpoint: str, vehicle_id: str) -> None:
        self.endpoint, self.vehicle_id = endpoint, vehicle_id
        self.seq: int | None = None
        self._lat: list[float] = []
        self._session: Any = None

    def start(self) -> None:
        from app.config import ZenohConfig
        from app.telemetry import keys, open_session, zenoh_config

        zc = ZenohConfig(mode="peer", listen=(), connect=(self.endpoint,))
        self._session = open_session(zenoh_config(zc), "the soak's track watch")
        self._sub = self._session.declare_subscriber(keys(self.vehicle_id)["track"], self._on_track)

    def _on_track(self, sample: Any) -> None:
        now = time.monotonic()
        with contextlib.suppress(ValueError, TypeError, KeyError):
            msg = json.loads(sample.payload.to_bytes())
            self.seq = int(msg["seq"])
            if msg.get("latency") is not None and msg.get("setpoint") is not None:
                self._lat.append((now - (float(msg["t"]) - float(msg["latency"]))) * 1e3)

    def latencies_ms(self) -> list[float]:
        """capture -> received of every track message that carried a setpoint (while following)."""
        return list(self._lat)

    def stop(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None


def _vehicle_id(cfg: Path) -> str:
    from app.config import load_config

    return load_config(str(cfg)).machine.vehicle_id


# ----------------------------------------------------------------------------------------- soak
def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of a process, MB."""
    fields = {}
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            k, _, v = line.partition(":")
            if k in ("VmRSS", "VmHWM"):
                fields[k] = int(v.split()[0]) * 1024 / 1e6
    return fields.get("VmRSS", math.nan), fields.get("VmHWM", math.nan)


def soak(seconds: float, footage: str | None, shared: Path, fps: float, tracker: str,
         config: str | None = None, service_repo: Path = REPO, recorder: bool = True,
         video: bool = False) -> dict[str, Any]:
    """Run the service for `seconds` of following; the report described in the module docstring.

    `recorder=False` runs it without a flight record; `video=True` with the H.264 stream on, sent to a
    loopback port nobody reads (the encoder's cost is what is measured)."""
    from drivers.clock import MonotonicClock
    from sim_harness.mock_vehicle import MockVehicle, MockVehicleConfig

    work = Path(tempfile.mkdtemp(prefix="tu3-soak-"))
    clip, what = pick_footage(footage, shared, work, fps)
    boxes, (w, h) = ground_truth(clip)
    port = _free_port()
    zport = _free_port(socket.SOCK_STREAM)
    cfg_text = Path(config).read_text() if config else ""
    cfg = work / "soak.toml"
    video_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # bound, never read: no ICMP refusals
    video_sink.bind(("127.0.0.1", 0))
    overrides: dict[str, dict[str, Any]] = {
        "machine": {"camera": str(clip), "camera_fps": fps, "camera_width": w, "camera_height": h,
                    "link": f"udpin:127.0.0.1:{port}", "record_dir": str(work / "flights") if recorder else "",
                    "zenoh": {"listen": [f"tcp/127.0.0.1:{zport}"]}},
        "tracker": {"name": tracker},
        "recorder": {"max_total_mb": 2000.0, "min_free_mb": 100.0},
    }
    if video:
        overrides["video"] = {"enabled": True, "host": "127.0.0.1", "port": int(video_sink.getsockname()[1])}
    cfg.write_text(_merge_toml(cfg_text, overrides))
    latency_file = work / "latency.json"
    watch = TrackWatch(f"tcp/127.0.0.1:{zport}", _vehicle_id(cfg))
    vehicle = MockVehicle(MockVehicleConfig(url=f"udpout:127.0.0.1:{port}"), MonotonicClock())
    vehicle.start()
    vehicle.pilot_arm_takeoff(10.0, "GUIDED")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("NOTIFY_SOCKET", None)
    extra = ["--latency-json", str(latency_file)] if service_repo == REPO else []
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "run", "--config", str(cfg), "--loop", *extra],
                            cwd=service_repo, env=env, stdout=subprocess.DEVNULL,
                            stderr=open(work / "service.log", "wb"))  # noqa: SIM115
    report: dict[str, Any] = {"service": _describe(service_repo), "footage": what, "fps": fps, "tracker": tracker,
                              "seconds": seconds, "recorder": recorder, "video": video, "cpu": cpu_name(),
                              "cores": os.cpu_count(), "load_before": os.getloadavg()[0],
                              "python": platform.python_version(), "engaged": False}
    samples: list[float] = []
    try:
        # Idle RSS once the service is up and has read frames for a while, before the first follow.
        deadline = time.monotonic() + 120.0
        while vehicle.received_count == 0 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        watch.start()
        time.sleep(3.0)
        report["rss_idle_mb"] = round(_rss(proc.pid)[0], 1)
        engages = 0
        t_engaged = -math.inf
        n_before = vehicle.setpoint_count
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end and proc.poll() is None:
            # An operator re-selects the car whenever the app stopped commanding for 2 s (lost it).
            recent = [sp for sp in vehicle.setpoints[-3:] if sp.moving]
            quiet = not recent or vehicle.clock.now() - recent[-1].t > 2.0
            if quiet and time.monotonic() - t_engaged > 3.0 and _engage(
                    vehicle, proc, boxes, watch, (w, h), deadline=time.monotonic() + 30.0):
                engages += 1
                t_engaged = time.monotonic()
            samples.append(_rss(proc.pid)[0])
            time.sleep(0.5)
        report["engaged"] = engages > 0
        report["engages"] = engages
        rss_end, hwm = _rss(proc.pid)
        report["rss_end_mb"] = round(rss_end, 1)
        report["rss_peak_mb"] = round(max([hwm, *samples]), 1)
        report["rss_last_half_growth_mb"] = (round(samples[-1] - samples[len(samples) // 2], 2)
                                             if len(samples) > 4 else None)
        report["setpoints_per_s_following"] = _setpoint_rate(vehicle.setpoints[n_before:])
        report["load_after"] = os.getloadavg()[0]
    finally:
        watch.stop()
        video_sink.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        vehicle.stop()
    report["service_exit"] = proc.returncode
    report.update(_cycles(work / "flights", fps))
    stages: dict[str, Any] = {}
    with contextlib.suppress(OSError, ValueError):
        stages = json.loads(latency_file.read_text())
    received = watch.latencies_ms()
    if received:
        stages["capture->zenoh received (soak)"] = {
            "n": len(received), "p50": round(float(np.percentile(received, 50)), 2),
            "p99": round(float(np.percentile(received, 99)), 2), "max": round(max(received), 2)}
    report["stages_ms"] = stages
    report["work_dir"] = str(work)
    return report


def _setpoint_rate(setpoints: list[Any]) -> float | None:
    """Accepted setpoints per second over the stretches the app was commanding (gaps over 1 s left out:
    the app had lost the car and said so)."""
    t = [sp.t for sp in setpoints if sp.accepted and sp.moving]
    if len(t) < 2:
        return None
    gaps = np.diff(t)
    following = float(gaps[gaps <= 1.0].sum())
    return round(int((gaps <= 1.0).sum()) / following, 2) if following > 0 else None


def _describe(repo: Path) -> str:
    """The checkout the service ran from: path and commit."""
    res = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return f"{repo} @ {res.stdout.strip() or '?'}"


def _engage(vehicle: Any, proc: subprocess.Popen[bytes], boxes: list[Any], watch: TrackWatch, size: tuple[int, int],
            deadline: float) -> bool:
    """TRACK_RECTANGLE on the ground-truth box of the frame the service shows now (normalised corners),
    as QGroundControl sends it, until the app ACKs it ACCEPTED (True) or the deadline passes."""
    w, h = size
    while time.monotonic() < deadline and proc.poll() is None:
        seq = watch.seq
        box = boxes[(seq - 1) % len(boxes)] if seq is not None and boxes else None
        if vehicle.received_count > 0 and box is not None:
            x, y, bw, bh = box
            n = len(vehicle.gcs_acks)
            vehicle.forward_gcs_command(TRACK_RECTANGLE, (x / w, y / h, (x + bw) / w, (y + bh) / h))
            t_sent = time.monotonic()
            while time.monotonic() - t_sent < 2.0:
                acks = [a for a in vehicle.gcs_acks[n:] if a[1] == TRACK_RECTANGLE]
                if acks:
                    if acks[0][2] == 0:
                        return True
                    break
                time.sleep(0.05)
        time.sleep(0.5)
    return False


def _cycles(flights: Path, fps: float) -> dict[str, Any]:
    """Latency and cycle jitter from the recorded cycles.jsonl of the (only) flight."""
    files = sorted(flights.glob("*/cycles.jsonl"))
    if not files:
        return {"latency_ms": None}
    lat: list[float] = []
    t_frames: list[float] = []
    engaged = 0
    for line in files[-1].read_text().splitlines():
        with contextlib.suppress(ValueError):
            c = json.loads(line)
            if c.get("seq") is None:
                continue
            t_frames.append(float(c["t"]))
            if c.get("latency") is not None:
                lat.append(float(c["latency"]) * 1e3)
            engaged += c.get("state") in ("ENGAGED", "COASTING")
    out: dict[str, Any] = {"cycles_with_frame": len(t_frames), "cycles_following": engaged}
    if lat:
        out["latency_ms"] = {"p50": round(float(np.percentile(lat, 50)), 2), "p99": round(float(np.percentile(lat, 99)), 2),
                             "max": round(max(lat), 2)}
    if len(t_frames) > 2:
        dev = np.abs(np.diff(t_frames) - 1.0 / fps) * 1e3
        out["cycle_jitter_ms"] = {"p50": round(float(np.percentile(dev, 50)), 2),
                                  "p99": round(float(np.percentile(dev, 99)), 2), "max": round(float(dev.max()), 2)}
    return out


def _merge_toml(text: str, overrides: dict[str, dict[str, Any]]) -> str:
    """`text` (a config) with `overrides` applied, validated by app.config, as TOML of the keys given only
    (so an older checkout of the service, `--service-repo`, reads it as well)."""
    import tomllib

    from app.config import _toml_literal, from_dict

    data = tomllib.loads(text) if text else {}
    for section, values in overrides.items():
        table = data.setdefault(section, {})
        for key, value in values.items():
            if isinstance(value, dict):
                table.setdefault(key, {}).update(value)
            else:
                table[key] = value
    from_dict(data, "<soak>")
    lines: list[str] = []

    def emit(name: str, table: dict[str, Any]) -> None:
        lines.append(f"[{name}]")
        nested = {k: v for k, v in table.items() if isinstance(v, dict) and k != "params"}
        lines.extend(f"{k} = {_toml_literal(v, f'{name}.{k}')}" for k, v in table.items() if k not in nested)
        for k, v in nested.items():
            emit(f"{name}.{k}", v)

    for section, table in data.items():
        emit(section, table)
    return "\n".join(lines) + "\n"


def cpu_name() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


# ------------------------------------------------------------------------------------ breakdown
#: Each step runs in a fresh interpreter after the previous ones; its RSS minus the previous step's is
#: what it costs. The last steps are the tracker the service builds and one second of tracking.
BREAKDOWN_STEPS: tuple[tuple[str, str], ...] = (
    ("python", "pass"),
    ("numpy", "import numpy"),
    ("opencv", "import cv2"),
    ("onnxruntime", "import onnxruntime"),
    ("pymavlink", "from pymavlink import mavutil; from pymavlink.dialects.v20 import ardupilotmega"),
    ("zenoh", "import zenoh"),
    ("app modules (run)", "import app.cli, app.service, app.pipeline, app.telemetry, app.recorder, "
                          "drivers.mavlink_link, drivers.sources"),
    ("tracker sessions", "from app.config import AppConfig; from app.service import build_configured_tracker; "
                         "t = build_configured_tracker(AppConfig())"),
    ("tracking 20 frames", "import numpy as np; f = np.random.default_rng(0).integers(0, 255, (480, 640, 3), "
                           "dtype=np.uint8); t.init(f, (300, 200, 60, 80)); [t.update(f) for _ in range(20)]"),
    ("zenoh session", "from app.telemetry import open_session, zenoh_config; from app.config import AppConfig; "
                      "s = open_session(zenoh_config(AppConfig().machine.zenoh, listen=('tcp/127.0.0.1:0',)), 'x')"),
)


def memory_breakdown() -> dict[str, float]:
    """RSS added by each of BREAKDOWN_STEPS (MB), plus the total, measured in fresh interpreters."""
    out: dict[str, float] = {}
    previous = 0.0
    for i, (name, _) in enumerate(BREAKDOWN_STEPS):
        code = "; ".join(step for _, step in BREAKDOWN_STEPS[: i + 1])
        probe = (f"{code}\nimport re\nprint(int(re.search(r'VmRSS:\\s+(\\d+)', "
                 f"open('/proc/self/status').read()).group(1)))")
        res = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=300)
        if res.returncode != 0:
            out[name] = math.nan
            log.warning("breakdown step %s failed: %s", name, res.stderr.strip().splitlines()[-1:])
            continue
        rss = int(res.stdout.strip().splitlines()[-1]) * 1024 / 1e6
        out[name] = round(rss - previous, 1)
        previous = rss
    out["total"] = round(previous, 1)
    return out
