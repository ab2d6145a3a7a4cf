"""What `tu3-follow COMMAND --help` says: written for the operator, not taken from the code's docstrings.

Each entry: what the command does (plain words, units named), and one example to copy. A test
(tests/test_cli_help.py) reads every help page and refuses class names, double backticks, module
paths and thread talk, which belong in docstrings.
"""

from __future__ import annotations

#: command -> (description, example command line)
HELP: dict[str, tuple[str, str]] = {
    "run": (
        "Run the follow service on the vehicle: read the camera, track the target the operator picks, and\n"
        "command the autopilot to turn toward it and keep its distance. Nothing is commanded until an\n"
        "operator engages following, the autopilot is in GUIDED and armed, and the target is tracked with\n"
        "confidence; a pilot's mode change always wins. Under systemd it reports ready once the camera\n"
        "gives frames and the link is up, and is restarted if it stops processing frames.\n"
        "For bench tests --camera may be a video file or a GOT-10k image folder (played in real time)\n"
        "and --link any MAVLink address (SITL: udpin:0.0.0.0:14550).",
        "tu3-follow run --config /etc/tu3-follow/config.toml",
    ),
    "sim": (
        "Fly the real app against a simulated ArduCopter on this computer, no hardware needed. --demo\n"
        "flies a procedural follow and a pilot mode change (and the shared clip person12_1 when ../shared\n"
        "is there) and writes videos, plots and summary.json under --out. --list shows the fault\n"
        "scenarios; --scenario NAME (or all) flies them; --footage DIR follows the target of an annotated\n"
        "clip. Runs are repeatable unless --realtime. Exit status 0 when every expectation held (the\n"
        "demo: no unsafe setpoint reached the vehicle), 1 otherwise, 2 on a bad argument.",
        "tu3-follow sim --scenario occlusion --report out/occlusion.json",
    ),
    "replay": (
        "Re-run a recorded flight (a folder the recorder wrote) through the tracker, smoother, controller\n"
        "and safety rules, and compare each setpoint and state with what flew. With the same tracker and\n"
        "config the setpoints are identical. --tracker logged reuses the recorded boxes to tune the\n"
        "smoother and controller alone; --compare replays a second config or tracker beside the first.\n"
        "With a groundtruth.txt in the flight folder both trackers are scored too.",
        "tu3-follow replay /var/lib/tu3-follow/flights/2026-12-17T10-00-00 --report out/replay.json",
    ),
    "eval": (
        "Score trackers on annotated footage the GOT-10k way: each starts on the first frame where the\n"
        "target is visible and is then run on every frame; reported are average overlap (AO), success\n"
        "rates at overlap 0.5 and 0.75, precision at 20 px, how often it says 'present' and 'gone'\n"
        "correctly (TPR, TNR), the long-term F-score, and time per frame in ms. Without --dataset it\n"
        "uses ../shared/data/sot, or the project's own rendered clips when ../shared is not there.",
        "tu3-follow eval --trackers bobby2,csrt --report out/eval.json --plot out/success.png\n"
        "  tu3-follow eval --dataset ../shared/data/sot --dataset ../shared/data/sot_more --split dev "
        "--trackers bobby2 --set anchor_slots=1 --report out/dev.json",
    ),
    "dataset": (
        "Make annotated tracking footage in the layout the other commands read. 'render' draws clips\n"
        "from the project's procedural scene (people and cars among look-alikes, hidden behind walls,\n"
        "leaving the frame and coming back) with exact labels; eval, bench, experiment and train use\n"
        "it by themselves when ../shared is not there. 'convert' turns a public data set you downloaded\n"
        "(UAV123, DTB70, OTB, GOT-10k, LaSOT) into this layout.",
        "tu3-follow dataset convert --from uav123 ~/data/UAV123 --out runs/uav123 --width 480",
    ),
    "testset": (
        "Build the held-out test set with frames where the target is absent: each test video as it is,\n"
        "plus a copy with 30 frames of another video spliced in and marked absent, so 'target gone'\n"
        "can be scored. Needs ../shared (the research videos). The folder goes under runs/.",
        "tu3-follow testset --split test --out runs/testset",
    ),
    "soak": (
        "Run the real follow service, as systemd would, against the simulated ArduCopter on footage,\n"
        "engage it the way QGroundControl does, follow for --seconds, stop it, and report as JSON: its\n"
        "memory (RSS in MB: idle, peak, at the end), capture-to-record latency (ms, median and 99th\n"
        "percentile), setpoints per second and the cycle jitter (ms). A measurement, not a test.",
        "tu3-follow soak --seconds 30 --json out/soak.json",
    ),
    "bench": (
        "Time trackers stage by stage (crop, inference, post-processing, and the app's smoothing) at 1\n"
        "and 2 CPU threads on the same decoded frames, and print median and 90th-percentile ms per\n"
        "frame with ratios against the first tracker. Without --dataset it uses ../shared/data/sot, or\n"
        "the project's rendered clips. Benchmarks report; they never pass or fail on a time.",
        "tu3-follow bench --trackers bobby2,csrt --json out/bench.json",
    ),
    "train": (
        "Train the BOBBY2 tracker on this CPU (needs the 'train' extra: make test installs it) with a\n"
        "progress bar, checkpoints every few minutes and --resume. --minutes is the wall-clock budget.\n"
        "Validation clips (the project's split, or clips marked 'split: validation') choose the best\n"
        "checkpoint. Without --data it uses ../shared/data/sot, or the project's rendered clips.",
        "tu3-follow train --config pi --out runs/pi191 --minutes 16 --search-size 191 --fusion mean",
    ),
    "export": (
        "Turn a training checkpoint into the two ONNX model files the vehicle runs (and, with --int8,\n"
        "their 8-bit versions calibrated on real frames). --select-from scores every snapshot of a\n"
        "training run on a set with absent frames and exports the best.",
        "tu3-follow export --checkpoint runs/pi191/best.pt --out runs/export/bobby2_pi --int8 --calib runs/valset",
    ),
    "experiment": (
        "The BOBBY2 paper's two experiments. 'distractors': fill 0/25/50/75 % of the exemplar buffer with\n"
        "background patches and report the success rate at overlap 0.25/0.50/0.75/0.90. 'dropping':\n"
        "skip every eta-th frame and report accuracy and the measured speed-up against eta/(eta-1).\n"
        "Both run on the validation clips of --dataset (default ../shared/data/sot, or the project's\n"
        "rendered clips), with the shipped BOBBY2 or, --tracker bobby2-paper(-fd30), the paper's parts\n"
        "on SiamFC (tracker/paper/).",
        "tu3-follow experiment dropping --tracker bobby2-paper-fd30 --max-frames 80 --report out/dropping-paper.json",
    ),
    "gcs": (
        "Ground-station commands from a terminal: follow a box or a point, stop, change a parameter in\n"
        "flight, watch the vehicle's status, or open the browser view. By default they go over zenoh to\n"
        "the vehicle (or a router) named by --connect; --transport mavlink sends QGroundControl's camera\n"
        "tracking commands through the autopilot instead. Boxes and points are in camera pixels.\n"
        "Exit status 0 accepted, 1 refused by the vehicle, 2 no answer or a bad argument.",
        "tu3-follow gcs follow --connect tcp/192.168.1.20:7447 --bbox 300,200,60,120",
    ),
    "doctor": (
        "Check everything before a flight, one line per check: the config, the camera (its mode and one\n"
        "frame), the tracker (ms for one frame), the link (the autopilot's mode and arming, waiting up\n"
        "to --timeout seconds for its heartbeat) and zenoh. Nothing is commanded: the link only listens.\n"
        "Exit status 0 when every check passed, 1 otherwise, 2 when the config itself is bad.",
        "tu3-follow doctor --config /etc/tu3-follow/config.toml",
    ),
}


def epilog(command: str) -> str:
    return f"example:\n  {HELP[command][1]}"
