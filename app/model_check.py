"""Build the configured tracker and self-check its model on this CPU before anything trusts it.

tracker/bobby2/selfcheck.py runs stored reference crops through the BOBBY2 graphs and compares them with
the fp32 outputs the export stored (tolerances and why are written there). What this module does with
the verdict, at service start and in `tu3-follow doctor`:

- int8 off on this CPU (its integer kernels saturate, as u8s8 did on x86 without VNNI): say so and run
  the fp32 graphs of the same export instead, self-checked in turn;
- fp32 off (a broken onnxruntime build, a damaged file) or a self-check that cannot run: refuse to
  follow, with the reason (the service puts it on zenoh status and in a STATUSTEXT).

Trackers without a BOBBY2 map-head model (the OpenCV peers, null, the paper head) are not checked.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from app.config import AppConfig
from app.configured_tracker import build_configured_tracker
from tracker.model_io import fp32_stem

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CheckedTracker:
    """The tracker to run; `refusal` is why following must not start (None: it may), `notes` what to tell."""

    tracker: Any
    refusal: str | None
    notes: tuple[str, ...]


def _stem(tracker: Any) -> Path | None:
    """The model stem of a BOBBY2 map-head tracker, else None (nothing to self-check)."""
    spec, params = getattr(tracker, "spec", None), getattr(tracker, "params", None)
    if spec is None or params is None or getattr(spec, "head", None) != "map" or params.model is None:
        return None
    return Path(params.model)


def check_tracker(tracker: Any) -> tuple[bool, str]:
    """(ok, one line) for the tracker's model on this CPU; (True, "not self-checked ...") without one."""
    from tracker.bobby2.selfcheck import SelfCheckError, check_model

    stem = _stem(tracker)
    if stem is None:
        return True, f"{getattr(tracker, 'name', '?')}: no BOBBY2 map model, not self-checked"
    try:
        verdict = check_model(stem)
    except SelfCheckError as exc:
        return False, f"model self-check could not run: {exc}"
    return verdict.ok, verdict.summary()


def checked_tracker(config: AppConfig) -> CheckedTracker:
    """The configured tracker, self-checked; int8 that is off here is replaced by its fp32 twin.

    Raises ServiceError (from build_configured_tracker) when the tracker cannot be built at all.
    """
    tracker = build_configured_tracker(config)
    ok, line = check_tracker(tracker)
    notes = [line]
    stem = _stem(tracker)
    if not ok and stem is not None and stem.name.endswith("-int8"):
        fp32 = fp32_stem(stem)
        note = f"int8 is off on this CPU ({line}); running the fp32 graphs {fp32.name} instead"
        log.warning("%s", note)
        notes = [note]
        cfg = replace(config, tracker=replace(config.tracker, name="bobby2", model=str(fp32)))
        tracker = build_configured_tracker(cfg)
        ok, line = check_tracker(tracker)
        notes.append(line)
    if not ok:
        log.error("refusing to follow: %s", line)
        return CheckedTracker(tracker, f"model self-check failed: {line}", tuple(notes))
    for n in notes:
        log.info("%s", n)
    return CheckedTracker(tracker, None, tuple(notes))
