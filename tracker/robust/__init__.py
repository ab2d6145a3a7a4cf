"""The robust evaluation protocol: many runs per video (OTB SRE/TRE), intervals against a baseline.

One run per video moves by more than the differences the project decides on (issue 22: the max-min AO
of one video over 7 starts averaged 0.42 for bobby2), so design choices are made with this instead:

    from tracker.robust import run_protocol
    report = run_protocol(["bobby2", "bobby2:anchor_slots=1"], sequences, variants="quick",
                          workers=2, baseline="bobby2")
    report.comparison("bobby2:anchor_slots=1").interval("AO")   # delta, low, high

Modules, one job each: variants (the starts), specs (tracker + overrides), cache, runner (processes),
bootstrap (intervals), report (figures and tables), protocol (`run_protocol`), cli (``eval --robust``).
"""

from tracker.robust.bootstrap import Comparison, Interval, paired_bootstrap, video_counts
from tracker.robust.protocol import ProtocolError, run_protocol
from tracker.robust.report import RobustReport, RunScore, TrackerResult, VideoRow, format_report
from tracker.robust.specs import BuildConfig, SpecError, TrackerSpec, parse_spec, parse_specs
from tracker.robust.variants import PRESETS, Start, Variant, VariantError, parse_variants, start_of

__all__ = [
    "PRESETS",
    "BuildConfig",
    "Comparison",
    "Interval",
    "ProtocolError",
    "RobustReport",
    "RunScore",
    "SpecError",
    "Start",
    "TrackerResult",
    "TrackerSpec",
    "Variant",
    "VariantError",
    "VideoRow",
    "format_report",
    "paired_bootstrap",
    "parse_spec",
    "parse_specs",
    "parse_variants",
    "run_protocol",
    "start_of",
    "video_counts",
]
