"""The shipped fp32/int8 pair gives the same tracking on this CPU, judged on many runs, not one (issue 26).

One run per video lets int8 rounding flip a whole clip (issue 22 measured up to 0.47 AO between fp32
and int8 of one model on a single run), so the pair is compared on the robust protocol's quick starts
(as-is, shifted and scaled first boxes, later starts) of three validation clips, uncached: the paired
bootstrap interval (over the videos) of int8 minus fp32 AO must reach into +-0.02, i.e. nothing shows
that they differ by more. That fails where int8 breaks (the old export on an AVX2/AVX-512 CPU without
VNNI: AO 0.07-0.12 against 0.5-0.8), not on the +-0.03 either way that rounding moves three clips
(measured here, AMD EPYC with VNNI, whole clips: fp32 0.765, int8 0.790, interval containing 0;
on the aerial split's 15 starts per video fp32 0.515, int8 0.502).
Whatever CPU runs the suite is the CPU this checks: the int8 kernels differ by CPU (VNNI or not, the
Pi's Cortex-A72), which is why this runs everywhere the suite does rather than once on one machine.
"""

from __future__ import annotations

import pytest
from conftest import shared_path

from tracker.datasets import load_got10k_sequence
from tracker.robust import run_protocol

CLIPS = ("person12_1", "car16_2", "truck4_2")  # validation videos: a person, a car, a small truck


@pytest.mark.slow
def test_fp32_and_int8_track_alike_over_many_starts() -> None:
    sequences = [load_got10k_sequence(shared_path("data", "sot", name)) for name in CLIPS]
    report = run_protocol(["bobby2", "bobby2-int8"], sequences, variants="quick", max_frames=120,
                          baseline="bobby2", use_cache=False)
    assert not report.skipped, report.skipped
    fp32, int8 = report.tracker("bobby2"), report.tracker("bobby2-int8")
    assert len(fp32.runs) == len(int8.runs) == 7 * len(CLIPS)
    ao = report.comparison("bobby2-int8").interval("AO")
    assert ao.low <= 0.02 and ao.high >= -0.02, (
        f"int8 AO {int8.pooled.AO:.3f} vs fp32 {fp32.pooled.AO:.3f} on this CPU: difference {ao.delta:+.3f} "
        f"[{ao.low:+.3f}, {ao.high:+.3f}]"
    )
