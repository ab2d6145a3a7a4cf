"""The held-out BOBBY2 test set: the test videos as they are, plus cut-away copies with absent frames.

Why: the test videos (`tracker.training.split.TEST_VIDEOS`) were never trained on and never used for
a choice, but none of them has a frame where the target is absent, so a tracker's "target gone"
verdict (TNR) could not be scored. This module builds, from those videos only, a GOT-10k-layout
folder that ``tu3-follow eval --dataset DIR`` reads with `tracker.datasets`:

- ``<name>``: the video as it is (frames, ``groundtruth.txt``, ``absence.label`` copied byte for byte);
- ``<name>_cut``: the same video with a block of frames from a DIFFERENT test video spliced in, as if
  the drone had turned away and back. The block is marked absent (``NaN,NaN,NaN,NaN`` rows and
  ``absence.label`` 1); after it the video continues from exactly the frame where it was cut, so the
  target comes back where the camera left it.

How the cut is placed (`CutPlan`, fixed so the numbers are reproducible):

- cut after 40 % of the video: the tracker has had time to settle on the target (the first 40 % is a
  normal tracking run) and 60 % is left to show whether it picks the target up again;
- block of 30 frames or 20 % of the video, whichever is smaller: 30 frames is 1-2 s at these clips'
  rates (15-30 fps), about how long a turn away lasts; the 20 % cap keeps short clips mostly present,
  so AO still measures tracking rather than absence;
- the block is taken from the middle of the donor video (a fixed place; the donor's own target plays
  no part) and scaled to cover this video's frame size, then centre-cropped, so no aspect distortion
  gives the splice away (Human3 is portrait, the donors landscape).

Which video donates the block (`BLOCK_SOURCES`) was chosen by looking at the donor frames: the donor
must not show the receiver's object class at a similar scale, or "absent" would be wrong in spirit
(a pedestrian clip must not receive a street full of pedestrians). Another test video is a different
scene, which is the point; a different object is not the target even if it looks alike.

Frames are COPIED, never hard-linked: a hard link shares the inode with ../shared, so anyone who later
wrote into a built frame in place would change the shared data. The whole set is about 30 MB.

The output folder is research data: it goes under ``runs/`` (gitignored) or a temporary folder. A
marker file (`MARKER`) tells a test-set folder from anything else, so a rebuild may replace it while
an unrelated non-empty folder is refused. The new set is built beside the target and swapped in at
the end, so an interrupted build never leaves a half-written set behind under the final name.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shutil
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracker.datasets import DatasetError, Sequence, load_got10k_sequence
from tracker.panaway import PanError, PanPath, PanPlan, plan_pan, view_of
from tracker.training.split import AERIAL_TEST_VIDEOS, TEST_VIDEOS, VALIDATION_VIDEOS, is_test

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_ROOT = PROJECT_ROOT.parent / "shared"
DEFAULT_SOURCE = SHARED_ROOT / "data" / "sot_extra"
SPLIT_SOURCES: dict[str, Path] = {
    "test": DEFAULT_SOURCE,
    "aerial": SHARED_ROOT / "data" / "sot_more",
    "validation": SHARED_ROOT / "data" / "sot",
}
#: File at the root of a built test set; its presence is what allows a rebuild to replace the folder.
MARKER = "testset.json"
MARKER_KIND = "tu3-follow testset"
CUT_SUFFIX = "_cut"
PAN_SUFFIX = "_pan"
JPEG_QUALITY = 95
NAN_ROW = "NaN,NaN,NaN,NaN"

#: receiver -> donor of the absent block, with the reason read off the donor's frames.
BLOCK_SOURCES: dict[str, str] = {
    # pedestrian in a street <- road traffic seen from a car (no pedestrian in the donor's middle block)
    "otb_Human3": "vot_car1",
    # joggers on a path <- rooftops from the air (no person at a visible scale)
    "otb_Jogging1": "uavtrack112_air_conditioning_box1",
    # cyclist from an elevated view <- rooftops from the air (no person or bicycle at a visible scale)
    "seq_Biker470": "uavtrack112_air_conditioning_box1",
    # rooftop unit from the air <- joggers on a grass slope (no roof, no rooftop unit)
    "uavtrack112_air_conditioning_box1": "otb_Jogging1",
    # car ahead on a road <- joggers on a grass slope (no vehicle)
    "vot_car1": "otb_Jogging1",
    # The dev split (`--split dev`) takes its donors by `choose_donor`'s class rule; the one pairing that
    # rule got wrong, seen on the donor's frames: uav123_wakeboard3's middle block shows the towing
    # boat at the receiver's scale. A boat on the sea <- a road with buses from above (no water, no boat).
    "uav123_boat5": "uavdt_S0310",
}


class TestsetError(Exception):
    """The test set cannot be built (missing clip, bad output folder); the message names the path."""

    __test__ = False  # not a pytest test class despite the name


@dataclass(frozen=True)
class CutPlan:
    """Where the absent block goes: after `cut_fraction` of the video, `block_frames` frames long at
    most and never more than `block_fraction` of the video (see the module docstring for why)."""

    cut_fraction: float = 0.4
    block_frames: int = 30
    block_fraction: float = 0.2

    def __post_init__(self) -> None:
        if not 0.0 < self.cut_fraction < 1.0:
            raise TestsetError(f"cut_fraction must be in (0, 1), got {self.cut_fraction}")
        if self.block_frames < 1:
            raise TestsetError(f"block_frames must be >= 1, got {self.block_frames}")
        if not 0.0 < self.block_fraction <= 1.0:
            raise TestsetError(f"block_fraction must be in (0, 1], got {self.block_fraction}")

    def cut(self, n: int) -> int:
        """Source frames kept before the block (0-based index of the first absent frame)."""
        return math.floor(self.cut_fraction * n)

    def block(self, n: int) -> int:
        """Length of the absent block for a video of `n` frames."""
        return min(self.block_frames, math.floor(self.block_fraction * n))


@dataclass(frozen=True)
class Splice:
    """One cut-away copy: `receiver` frames [0, cut), then donor frames [donor_start, donor_start +
    length) marked absent, then receiver frames [cut, end)."""

    receiver: str
    donor: str
    cut: int
    length: int
    donor_start: int

    @property
    def name(self) -> str:
        return self.receiver + CUT_SUFFIX


# ---------------------------------------------------------------------------------------------------
# Planning (pure)


def choose_donor(receiver: str, names: list[str], classes: Mapping[str, str]) -> str:
    """The video that gives `receiver` its absent block.

    `BLOCK_SOURCES` when it names a donor among `names`; otherwise (a video set other than the project's
    test videos) the next name after `receiver` in sorted order whose object class differs, else simply
    the next name, with a warning, because nobody has looked at those frames.
    """
    donor = BLOCK_SOURCES.get(receiver)
    if donor is not None and donor in names and donor != receiver:
        return donor
    ordered = sorted(names)
    i = ordered.index(receiver)
    others = ordered[i + 1 :] + ordered[:i]
    if not others:
        raise TestsetError(f"{receiver}: a cut-away copy needs a second video to take the absent block from")
    own = _class_word(classes.get(receiver, ""))
    for other in others:
        if own and _class_word(classes.get(other, "")) not in ("", own):
            log.warning("%s: no vetted block source; using %s (different object class)", receiver, other)
            return other
    log.warning("%s: no vetted block source and no video of another class; using %s", receiver, others[0])
    return others[0]


def _class_word(object_class: str) -> str:
    """``person (cyclist, elevated view)`` -> ``person``: the class without its description, with
    the classes that show the same thing at the same scale merged (`CLASS_GROUPS`: a bike's rider is a
    person, a bus from above is a vehicle like a car)."""
    words = object_class.strip().lower().split()
    word = words[0] if words else ""
    return CLASS_GROUPS.get(word, word)


#: Object classes a donor block would show "alike" (see `choose_donor`): the word -> its group.
CLASS_GROUPS: dict[str, str] = {
    "bike+rider": "person",
    "motorbike+rider": "person",
    "face": "person",
    "car": "vehicle",
    "truck": "vehicle",
    "bus": "vehicle",
}


def plan_splice(receiver: Sequence, donor: Sequence, plan: CutPlan) -> Splice:
    """Place the absent block of `receiver` per `plan`, checking the init frame stays present."""
    n = len(receiver)
    cut, length = plan.cut(n), plan.block(n)
    if length < 1:
        raise TestsetError(f"{receiver.name}: {n} frames is too short for an absent block (plan {plan})")
    if len(donor) < length:
        raise TestsetError(
            f"{receiver.name}: block source {donor.name} has {len(donor)} frames, the block needs {length}"
        )
    first = receiver.first_present()
    if cut <= first:
        raise TestsetError(
            f"{receiver.name}: the cut at frame {cut + 1} would come before the first visible frame "
            f"{first + 1} (the tracker's init frame must stay present)"
        )
    return Splice(receiver.name, donor.name, cut, length, (len(donor) - length) // 2)


# ---------------------------------------------------------------------------------------------------
# Paths


def _is_within(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def _check_output(out: Path, source_roots: list[Path]) -> None:
    """Refuse outputs that could damage shared data, the source, the repository or someone's folder."""
    protected = [(root, "the source root") for root in source_roots] + [(SHARED_ROOT.resolve(), "../shared")]
    for root, what in protected:
        if _is_within(out, root):
            raise TestsetError(f"{out}: refusing to write inside {what} ({root}); use runs/ or a tmp dir")
    for root in source_roots:
        if _is_within(root, out):
            raise TestsetError(f"{out}: the source root {root} is inside it; choose another folder")
    if _is_within(out, PROJECT_ROOT) and not _is_within(out, PROJECT_ROOT / "runs"):
        raise TestsetError(
            f"{out}: inside the repository but not under runs/ (research data must not be committed)"
        )
    if out.exists() and not out.is_dir():
        raise TestsetError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not is_testset(out):
        raise TestsetError(
            f"{out}: not empty and not a test set (no {MARKER}); refusing to replace it, choose an empty "
            "or new folder"
        )


def is_testset(folder: Path) -> bool:
    """True if `folder` holds a test set this module built (its marker file says so)."""
    try:
        marker = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(marker, dict) and marker.get("kind") == MARKER_KIND


def _load_sources(source_roots: list[Path], names: list[str]) -> dict[str, tuple[Sequence, Path]]:
    """Each name's sequence and the root it was found in (the first root that holds it)."""
    sources: dict[str, tuple[Sequence, Path]] = {}
    for name in names:
        root = next((r for r in source_roots if (r / name).is_dir()), None)
        if root is None:
            where = " or ".join(str(r / name) for r in source_roots)
            raise TestsetError(f"test video {name} is missing: {where} does not exist")
        try:
            sources[name] = (load_got10k_sequence(root / name), root)
        except DatasetError as exc:
            raise TestsetError(f"test video {name}: {exc}") from exc
    return sources


def clip_names(source_roots: Iterable[Path]) -> list[str]:
    """Every GOT-10k clip folder (one holding ``groundtruth.txt``) directly under the roots, sorted."""
    names: set[str] = set()
    for root in source_roots:
        if Path(root).is_dir():
            names.update(p.parent.name for p in Path(root).glob("*/groundtruth.txt"))
    return sorted(names)


# ---------------------------------------------------------------------------------------------------
# Writing


def _frame_size(seq: Sequence) -> tuple[int, int]:
    """(width, height) of the sequence's first frame."""
    image = seq.read_frame(0)
    return int(image.shape[1]), int(image.shape[0])


def cover_resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Scale `image` to cover `size` = (width, height) keeping its aspect ratio, then centre-crop."""
    import cv2

    width, height = size
    h, w = image.shape[:2]
    scale = max(width / w, height / h)
    new_w, new_h = max(width, round(w * scale)), max(height, round(h * scale))
    interpolation = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
    scaled = cv2.resize(image, (new_w, new_h), interpolation=interpolation)
    x0, y0 = (new_w - width) // 2, (new_h - height) // 2
    return np.ascontiguousarray(scaled[y0 : y0 + height, x0 : x0 + width])


def _gt_lines(seq: Sequence) -> tuple[list[str], list[str]]:
    """The source's ground-truth and absence lines as written (present boxes are copied verbatim)."""
    folder = seq.frame_paths[0].parent
    gt = (folder / "groundtruth.txt").read_text(encoding="utf-8-sig").splitlines()[: len(seq)]
    absence = ["1" if a else "0" for a in seq.absent]
    return [line.strip() for line in gt], absence


def _write_meta(path: Path, fields: Mapping[str, str]) -> None:
    """``[METAINFO]`` then one ``key: value`` line per field, the shared clips' convention."""
    lines = ["[METAINFO]"]
    for key, value in fields.items():
        lines.append(f"{key}: {' '.join(str(value).split())}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _frame_name(index: int) -> str:
    return f"{index + 1:08d}.jpg"


def _copy_as_is(seq: Sequence, out_dir: Path, source_root: Path, size: tuple[int, int], bar: Any) -> None:
    out_dir.mkdir()
    for i, src in enumerate(seq.frame_paths):
        shutil.copyfile(src, out_dir / _frame_name(i))
        bar.update(1)
    src_dir = seq.frame_paths[0].parent
    shutil.copyfile(src_dir / "groundtruth.txt", out_dir / "groundtruth.txt")
    if (src_dir / "absence.label").is_file():
        shutil.copyfile(src_dir / "absence.label", out_dir / "absence.label")
    else:
        _, absence = _gt_lines(seq)
        (out_dir / "absence.label").write_text("\n".join(absence) + "\n", encoding="utf-8")
    meta = {
        **seq.meta,
        "frames": str(len(seq)),
        "absent_frames": str(int(seq.absent.sum())),
        "image_size": f"{size[0]}x{size[1]}",
        "testset_role": "test video as it is",
        "testset_clip": seq.name,
        "testset_clip_root": str(source_root),
    }
    _write_meta(out_dir / "meta_info.ini", meta)


def _write_cut(
    seq: Sequence,
    donor: Sequence,
    splice: Splice,
    out_dir: Path,
    source_root: Path,
    size: tuple[int, int],
    plan: CutPlan,
    bar: Any,
) -> None:
    import cv2

    out_dir.mkdir()
    index = 0
    for src in seq.frame_paths[: splice.cut]:
        shutil.copyfile(src, out_dir / _frame_name(index))
        index += 1
        bar.update(1)
    for j in range(splice.donor_start, splice.donor_start + splice.length):
        image = cover_resize(donor.read_frame(j), size)
        target = out_dir / _frame_name(index)
        if not cv2.imwrite(str(target), image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
            raise TestsetError(f"{target}: cannot write frame")
        index += 1
        bar.update(1)
    for src in seq.frame_paths[splice.cut :]:
        shutil.copyfile(src, out_dir / _frame_name(index))
        index += 1
        bar.update(1)
    gt, absence = _gt_lines(seq)
    gt = gt[: splice.cut] + [NAN_ROW] * splice.length + gt[splice.cut :]
    absence = absence[: splice.cut] + ["1"] * splice.length + absence[splice.cut :]
    (out_dir / "groundtruth.txt").write_text("\n".join(gt) + "\n", encoding="utf-8")
    (out_dir / "absence.label").write_text("\n".join(absence) + "\n", encoding="utf-8")
    first, last = splice.cut + 1, splice.cut + splice.length
    meta = {
        **seq.meta,
        "frames": str(len(seq) + splice.length),
        "absent_frames": str(int(seq.absent.sum()) + splice.length),
        "image_size": f"{size[0]}x{size[1]}",
        "testset_role": "cut-away copy: the camera turns to another scene and back",
        "testset_clip": seq.name,
        "testset_clip_root": str(source_root),
        "cut_after_frame": str(splice.cut),
        "absent_block": f"{first}-{last}",
        "block_source": donor.name,
        "block_source_frames": f"{splice.donor_start + 1}-{splice.donor_start + splice.length}",
        "block_resize": f"scaled to cover {size[0]}x{size[1]}, centre-cropped",
        "resumes_at_source_frame": str(splice.cut + 1),
        "cut_rule": (
            f"cut after floor({plan.cut_fraction} * frames); block = min({plan.block_frames}, "
            f"floor({plan.block_fraction} * frames)) frames from the middle of the block source"
        ),
    }
    _write_meta(out_dir / "meta_info.ini", meta)


def _write_pan(seq: Sequence, path: PanPath, out_dir: Path, source_root: Path, plan: PanPlan, bar: Any) -> None:
    import cv2

    out_dir.mkdir()
    for i in range(len(seq)):
        image = view_of(seq.read_frame(i), path.origins[i], path.view)
        target = out_dir / _frame_name(i)
        if not cv2.imwrite(str(target), image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
            raise TestsetError(f"{target}: cannot write frame")
        bar.update(1)
    gt = [NAN_ROW if a else ",".join(f"{v:.2f}" for v in box) for box, a in zip(path.boxes, path.absent, strict=True)]
    (out_dir / "groundtruth.txt").write_text("\n".join(gt) + "\n", encoding="utf-8")
    (out_dir / "absence.label").write_text("\n".join("1" if a else "0" for a in path.absent) + "\n", encoding="utf-8")
    away = np.flatnonzero(path.absent & ~np.asarray(seq.absent, dtype=bool))
    meta = {
        **seq.meta,
        "frames": str(len(seq)),
        "absent_frames": str(int(path.absent.sum())),
        "image_size": f"{path.view[0]}x{path.view[1]}",
        "testset_role": "pan-away copy: a narrower camera follows lazily, turns away and back (tracker/panaway.py)",
        "testset_clip": seq.name,
        "testset_clip_root": str(source_root),
        "turn_at_frame": str(path.turn + 1),
        "turn_direction": path.direction,
        "turned_away_frames": f"{path.added} ({away[0] + 1}-{away[-1] + 1})" if away.size else "0",
        "pan_plan": (
            f"view {plan.view_fraction} of the frame, follow gain {plan.follow_gain}, turn after {plan.turn_fraction} "
            f"of the clip, away min({plan.away_frames}, {plan.away_fraction} x frames) + 2 x {plan.ramp_frames} "
            f"ramp frames, absent below {plan.visible_fraction} of the box in view"
        ),
    }
    _write_meta(out_dir / "meta_info.ini", meta)


def build_testset(
    source_root: Path | list[Path],
    out: Path,
    names: Iterable[str] = TEST_VIDEOS,
    *,
    plan: CutPlan | None = None,
    pan: PanPlan | None = None,
    progress: bool = True,
) -> list[str]:
    """Build the test set from `names` under `source_root` into `out`; returns the sequence names.

    `source_root` may be a list of roots (the dev split spans ../shared's three): each name is read
    from the first root that holds it, and donors come from the same `names`, whichever root.

    Idempotent: an old test set at `out` is replaced as a whole. Refuses (TestsetError) an output inside
    `source_root`, ../shared or the repository outside runs/, and a non-empty folder that is not a test
    set. A missing test video is an error naming it.

    `pan`: also write a pan-away copy (``<name>_pan``, tracker/panaway.py) of every video that has room
    for one; a video without (its target too large, or never near enough an edge) is listed in the
    marker's ``pan_skipped`` with the reason.
    """
    from tqdm import tqdm

    plan = plan or CutPlan()
    roots = [Path(r).expanduser().resolve() for r in (source_root if isinstance(source_root, list) else [source_root])]
    out = Path(out).expanduser().resolve()
    wanted = sorted(dict.fromkeys(names))
    if len(wanted) < 2:
        raise TestsetError(f"need at least two test videos (a block comes from another one), got {wanted}")
    for root in roots:
        if not root.is_dir():
            raise TestsetError(f"{root}: source root does not exist")
    _check_output(out, roots)
    loaded = _load_sources(roots, wanted)
    sources = {n: seq for n, (seq, _) in loaded.items()}
    clip_root = {n: root for n, (_, root) in loaded.items()}
    classes = {n: s.meta.get("object_class", "") for n, s in sources.items()}
    splices = {n: plan_splice(sources[n], sources[choose_donor(n, wanted, classes)], plan) for n in wanted}
    sizes = {n: _frame_size(s) for n, s in sources.items()}
    pans: dict[str, PanPath] = {}
    pan_skipped: dict[str, str] = {}
    if pan is not None:
        for n in wanted:
            try:
                pans[n] = plan_pan(sources[n], sizes[n], pan)
            except PanError as exc:
                log.warning("no pan-away copy: %s", exc)
                pan_skipped[n] = str(exc)

    staging = out.parent / f".{out.name}.building"
    old = out.parent / f".{out.name}.old"
    for leftover in (staging, old):
        if leftover.exists():
            if not is_testset(leftover):
                raise TestsetError(f"{leftover}: left from an earlier build but not a test set; remove it")
            shutil.rmtree(leftover)
    staging.mkdir(parents=True)
    order = [n for name in wanted for n in (name, splices[name].name, *([name + PAN_SUFFIX] if name in pans else []))]
    marker = {
        "kind": MARKER_KIND,
        "source_root": str(roots[0]) if len(roots) == 1 else [str(r) for r in roots],
        "sequences": order,
        "plan": {
            "cut_fraction": plan.cut_fraction,
            "block_frames": plan.block_frames,
            "block_fraction": plan.block_fraction,
        },
        "splices": {
            s.name: {
                "receiver": s.receiver,
                "donor": s.donor,
                "cut": s.cut,
                "length": s.length,
                "donor_start": s.donor_start,
            }
            for s in splices.values()
        },
        "pan_plan": None if pan is None else {k: getattr(pan, k) for k in pan.__dataclass_fields__},
        "pan_skipped": pan_skipped,
        "complete": False,
    }
    (staging / MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")
    total = sum(2 * len(s) + splices[n].length + (len(s) if n in pans else 0) for n, s in sources.items())
    try:
        with tqdm(total=total, desc="testset", unit="frame", disable=not progress, leave=False) as bar:
            for name in wanted:
                seq, splice = sources[name], splices[name]
                bar.set_postfix_str(name)
                _copy_as_is(seq, staging / name, clip_root[name], sizes[name], bar)
                _write_cut(
                    seq,
                    sources[splice.donor],
                    splice,
                    staging / splice.name,
                    clip_root[name],
                    sizes[name],
                    plan,
                    bar,
                )
                if pan is not None and name in pans:
                    _write_pan(seq, pans[name], staging / (name + PAN_SUFFIX), clip_root[name], pan, bar)
    except (OSError, DatasetError) as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise TestsetError(f"building {staging}: {exc}") from exc
    (staging / "list.txt").write_text("\n".join(order) + "\n", encoding="utf-8")
    marker["complete"] = True
    (staging / MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")
    if out.exists():
        out.rename(old)
    staging.rename(out)
    if old.exists():
        shutil.rmtree(old)
    log.info("test set: %d sequences in %s", len(order), out)
    return order


# ---------------------------------------------------------------------------------------------------
# CLI (``tu3-follow testset``)


SPLITS: dict[str, frozenset[str] | None] = {
    "test": TEST_VIDEOS,
    "aerial": AERIAL_TEST_VIDEOS,
    "validation": VALIDATION_VIDEOS,
    "dev": None,  # every clip of the sources that is not a test video
}
DEV_SOURCES = [SHARED_ROOT / "data" / d for d in ("sot", "sot_extra", "sot_more")]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output folder (under runs/ or a tmp dir)")
    parser.add_argument(
        "--source",
        type=Path,
        action="append",
        default=None,
        help="folder holding the split's videos; repeat it to read several (default: ../shared/data/sot_extra "
        "for test, sot_more for aerial, sot for validation, all three for dev)",
    )
    parser.add_argument(
        "--split",
        choices=tuple(SPLITS),
        default="test",
        help="test: the 14 Dec test videos (default, --source ../shared/data/sot_extra); aerial: the aerial "
        "test videos (--source ../shared/data/sot_more); validation: the same cut-away set of the validation "
        "videos (--source ../shared/data/sot), what BOBBY2's checkpoint and presence threshold were chosen on; "
        "dev: every non-test clip of the sources (train + validation, 33 clips of ../shared), each with a "
        "cut-away copy, so run-time choices can be judged on absences from many videos",
    )
    parser.add_argument(
        "--pan-away",
        action="store_true",
        help="also write a pan-away copy of each video (<name>_pan): a camera half the frame's size follows the "
        "target lazily, turns away so it leaves across the edge for up to 30 frames, and turns back; "
        "e.g. tu3-follow testset --split dev --pan-away --out runs/devpan",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    split = getattr(args, "split", "test")
    given = args.source
    if isinstance(given, (str, Path)):
        given = [given]
    sources = [Path(g) for g in given] if given else (DEV_SOURCES if split == "dev" else [SPLIT_SOURCES[split]])
    fixed = SPLITS[split]
    names_wanted = fixed if fixed is not None else [n for n in clip_names(sources) if not is_test(n)]
    try:
        names = build_testset(
            sources,
            args.out,
            names_wanted,
            pan=PanPlan() if getattr(args, "pan_away", False) else None,
            progress=not getattr(args, "no_progress", False),
        )
    except TestsetError as exc:
        print(f"testset: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out).expanduser().resolve()
    print(f"test set: {out} ({len(names)} sequences)")
    print(
        f"next: tu3-follow eval --dataset {out} --trackers nano,csrt,bobby2,bobby2-int8 "
        f"--report runs/eval/{split}.json --plot runs/eval/{split}.png"
    )
    return 0
