"""The project's fixed split, by video: training, validation (choices), test (reported once).

Validation videos (clip names in ../shared/data/sot) choose checkpoints and runtime settings. Test
videos (clip names in ../shared/data/sot_extra) are never trained on and never used for a choice: they
are scored once, at the end, including cut-away copies with absent frames (tracker/testset.py).
Every other clip and every synthetic sequence is training data. car16 and truck4 are each split into
two clips, both halves in validation.
"""

from __future__ import annotations

VALIDATION_VIDEOS: frozenset[str] = frozenset(
    {"person12_1", "building5", "wakeboard7", "car16_1", "car16_2", "truck4_1", "truck4_2"}
)
TEST_VIDEOS: frozenset[str] = frozenset(
    {"otb_Human3", "otb_Jogging1", "vot_car1", "seq_Biker470", "uavtrack112_air_conditioning_box1"}
)


def is_validation(name: str) -> bool:
    """True for a validation clip (an unknown name is a training clip)."""
    return name in VALIDATION_VIDEOS


def is_test(name: str) -> bool:
    """True for a test clip (never trained on, never used for a choice)."""
    return name in TEST_VIDEOS
