"""The project's fixed train/validation split, by video. Never train on these."""

from __future__ import annotations

# Validation videos (clip names in ../shared/data/sot); every other clip there, all of sot_extra and
# every synthetic sequence are training data. car16 and truck4 are each split into two clips.
VALIDATION_VIDEOS: frozenset[str] = frozenset(
    {"person12_1", "building5", "wakeboard7", "car16_1", "car16_2", "truck4_1", "truck4_2"}
)


def is_validation(name: str) -> bool:
    """True for a validation clip (an unknown name is a training clip)."""
    return name in VALIDATION_VIDEOS
