"""The one rule book for every command path: zenoh `cmd`, MAVLink camera commands, `gcs ui`, the `gcs` CLI.

Parsing: a command is at most `MAX_COMMAND_BYTES` of UTF-8 JSON, nested at most `MAX_JSON_DEPTH` deep,
with number literals of at most `MAX_NUMBER_CHARS` characters and no NaN/Infinity. `load_json` checks
all of that before or while decoding, so no input reaches Python's recursion limit (RecursionError
from JSON nested 1,000+ deep), its int-string limit (ValueError over 4,300 digits) or a float overflow
(OverflowError for 309-4,300 digit integers in `float()` / `math.isfinite`): issue 17 hit all three.

Geometry, in pixels of the vehicle's camera frame, the same for every path (issue 17 measured the
browser refusing under 4 px, zenoh under 2 px and MAVLink accepting a 0.0001 px rectangle):
- every number is finite;
- a box is at least `MIN_BOX_PX` on each side (after clipping the edge slack below);
- a box lies inside the frame, give or take `EDGE_SLACK_PX` of canvas rounding, or it is refused
  (never clipped to something else the operator did not draw);
- a point lies inside the frame, and the box made around it is at least `MIN_BOX_PX` too.

Answers: a refusal's reason quotes the operator's input through `quote` (at most `QUOTE_CHARS`
characters), and `short` caps any reason, so a reply or a log line never carries a payload back.
"""

from __future__ import annotations

import json
import math
from typing import Any

from app.errors import CommandError
from drivers.vehicle import TrackCommand, TrackCommandKind

#: Largest command payload (bytes). The biggest real command (a follow with a token) is ~120 bytes.
MAX_COMMAND_BYTES = 4096
#: Deepest nesting of JSON objects/lists; a command needs 2 (an object holding a list).
MAX_JSON_DEPTH = 8
#: Longest number literal; a float64 needs at most 24 characters.
MAX_NUMBER_CHARS = 40
#: Longest quote of operator input in a reason.
QUOTE_CHARS = 80
#: Longest reason in a reply or a log line.
MAX_REASON_CHARS = 240
#: Smallest box a follow may start on, pixels on each side. The browser view drew its boxes with a
#: 4 px minimum from the start (issue 9); a tracker's template from fewer pixels is noise.
MIN_BOX_PX = 4.0
#: Slack for a box drawn exactly on the frame's edge (canvas rounding), pixels.
EDGE_SLACK_PX = 0.5
#: Tolerance for float round trips pixels -> normalised -> pixels.
_EPS_PX = 1e-6


def quote(value: Any, limit: int = QUOTE_CHARS) -> str:
    """`repr(value)` cut to `limit` characters (with the full length said), for a reason or a log line."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 256:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"  # printing it costs time
    try:
        text = repr(value)
    except (ValueError, RecursionError):  # an int too long to print, a structure too deep to walk
        text = f"<{type(value).__name__}>"
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} chars)"


def short(reason: str, limit: int = MAX_REASON_CHARS) -> str:
    """A reason cut to `limit` characters: nothing in a reply or a log line is ever longer."""
    reason = " ".join(str(reason).split())
    return reason if len(reason) <= limit else reason[: limit - 3] + "..."


def _number_hook(kind: str, convert: Any) -> Any:
    def parse(text: str) -> Any:
        if len(text) > MAX_NUMBER_CHARS:
            raise CommandError(f"number {quote(text, 24)} is longer than {MAX_NUMBER_CHARS} characters")
        value = convert(text)
        if kind == "float" and not math.isfinite(value):
            raise CommandError(f"number {quote(text, 24)} is out of range")
        return value

    return parse


def _refuse_constant(name: str) -> Any:
    raise CommandError(f"{name} is not a number a command may carry")


def json_depth(text: str) -> int:
    """How deeply `[` / `{` nest in `text`, outside strings (linear, no recursion)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def load_json(payload: bytes | str, what: str = "command", max_bytes: int = MAX_COMMAND_BYTES) -> Any:
    """Decode one JSON document within the limits above; CommandError (one line) says which limit."""
    size = len(payload.encode("utf-8", "surrogatepass") if isinstance(payload, str) else payload)
    if size > max_bytes:
        raise CommandError(f"{what} is {size} bytes; at most {max_bytes} are accepted")
    if isinstance(payload, bytes | bytearray | memoryview):
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CommandError(f"{what} is not UTF-8 (byte {exc.start})") from None
    else:
        text = payload
    if json_depth(text) > MAX_JSON_DEPTH:
        raise CommandError(f"{what} nests deeper than {MAX_JSON_DEPTH} levels")
    try:
        return json.loads(text, parse_int=_number_hook("int", int), parse_float=_number_hook("float", float),
                          parse_constant=_refuse_constant)
    except json.JSONDecodeError as exc:
        raise CommandError(f"{what} is not valid JSON: {exc.msg} at character {exc.pos}") from None
    except (ValueError, RecursionError, OverflowError) as exc:  # belt and braces: the checks above prevent these
        raise CommandError(f"{what} cannot be decoded: {short(str(exc), 80)}") from None


def finite(name: str, value: Any) -> float:
    """`value` as a finite float (bools and strings are not numbers); CommandError names `name`."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CommandError(f"{name} must be a finite number, got {quote(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise CommandError(f"{name} is out of range, got {quote(value)}") from None
    if not math.isfinite(out):
        raise CommandError(f"{name} must be finite, got {quote(value)}")
    return out


def numbers(name: str, value: Any, n: int) -> tuple[float, ...]:
    """`value` as a list of `n` finite floats; CommandError names `name` and quotes the input."""
    if not isinstance(value, list | tuple) or len(value) != n:
        raise CommandError(f"{name} must be a list of {n} numbers, got {quote(value)}")
    return tuple(finite(f"{name}[{i}]", v) for i, v in enumerate(value))


def _fmt(values: tuple[float, ...]) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def frame_box(x: float, y: float, w: float, h: float, frame: tuple[int, int],
              min_px: float = MIN_BOX_PX) -> tuple[float, float, float, float]:
    """A pixel box [x, y, w, h] checked against the rules -> its corners (x1, y1, x2, y2) inside the frame."""
    fw, fh = frame
    vals = (x, y, w, h)
    if not all(math.isfinite(v) for v in vals):
        raise CommandError(f"box {_fmt(vals)} must be finite numbers")
    if x < -EDGE_SLACK_PX or y < -EDGE_SLACK_PX or x + w > fw + EDGE_SLACK_PX or y + h > fh + EDGE_SLACK_PX:
        raise CommandError(f"box {_fmt(vals)} reaches outside the {fw}x{fh} frame")
    x1, y1, x2, y2 = max(0.0, x), max(0.0, y), min(float(fw), x + w), min(float(fh), y + h)
    if x2 - x1 < min_px - _EPS_PX or y2 - y1 < min_px - _EPS_PX:
        raise CommandError(f"box {_fmt(vals)} is {max(0.0, x2 - x1):.3g}x{max(0.0, y2 - y1):.3g} px: "
                           f"a follow needs at least {min_px:g} px on each side")
    return x1, y1, x2, y2


def frame_point(px: float, py: float, frame: tuple[int, int]) -> tuple[float, float]:
    """A pixel point checked to be finite and inside the frame."""
    fw, fh = frame
    if not (math.isfinite(px) and math.isfinite(py)):
        raise CommandError(f"point {_fmt((px, py))} must be finite numbers")
    if not (0 <= px < fw and 0 <= py < fh):
        raise CommandError(f"point {_fmt((px, py))} is outside the {fw}x{fh} frame")
    return px, py


def point_box(cmd: TrackCommand, frame: tuple[int, int], point_box_size: float) -> tuple[float, float, float, float]:
    """The pixel init box (x, y, w, h) around a normalised POINT command, clipped to the frame."""
    fw, fh = frame
    half = (cmd.radius if cmd.radius > 0 else point_box_size / 2) * fh
    cx, cy = cmd.x1 * fw, cmd.y1 * fh
    x1, y1 = max(0.0, cx - half), max(0.0, cy - half)
    x2, y2 = min(float(fw), cx + half), min(float(fh), cy + half)
    return x1, y1, x2 - x1, y2 - y1


def check_form(cmd: TrackCommand) -> str | None:
    """Why a normalised track command is malformed whatever the frame (None: fine)."""
    vals = (cmd.x1, cmd.y1, cmd.x2, cmd.y2, cmd.radius)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in vals):
        return "coordinates must be finite numbers"
    if cmd.kind is TrackCommandKind.RECTANGLE:
        if not all(0.0 <= v <= 1.0 for v in vals[:4]):
            return f"rectangle {_fmt(vals[:4])} must lie in 0..1 (normalised)"
        if cmd.x2 <= cmd.x1 or cmd.y2 <= cmd.y1:
            return f"rectangle {_fmt(vals[:4])} needs x1 < x2 and y1 < y2"
    elif cmd.kind is TrackCommandKind.POINT:
        if not (0.0 <= cmd.x1 <= 1.0 and 0.0 <= cmd.y1 <= 1.0):
            return f"point {_fmt(vals[:2])} must lie in 0..1 (normalised)"
        if not 0.0 <= cmd.radius <= 0.5:
            return f"point radius {cmd.radius:.6g} must be in [0, 0.5]"
    return None


def check_track(cmd: TrackCommand, frame: tuple[int, int], point_box_size: float) -> str | None:
    """Why a normalised follow command breaks the rules on this frame (None: it may start a follow).

    The last check every path passes (the pipeline's `engage`): MAVLink commands arrive normalised,
    zenoh and browser boxes were checked in pixels already and are checked here again.
    """
    bad = check_form(cmd)
    if bad is not None:
        return bad
    fw, fh = frame
    try:
        if cmd.kind is TrackCommandKind.RECTANGLE:
            frame_box(cmd.x1 * fw, cmd.y1 * fh, (cmd.x2 - cmd.x1) * fw, (cmd.y2 - cmd.y1) * fh, frame)
        elif cmd.kind is TrackCommandKind.POINT:
            x, y, w, h = point_box(cmd, frame, point_box_size)
            if w < MIN_BOX_PX - _EPS_PX or h < MIN_BOX_PX - _EPS_PX:
                return (f"the box around point {_fmt((cmd.x1, cmd.y1))} (radius {cmd.radius:.6g}) is "
                        f"{w:.3g}x{h:.3g} px: a follow needs at least {MIN_BOX_PX:g} px on each side")
    except CommandError as exc:
        return str(exc)
    return None
