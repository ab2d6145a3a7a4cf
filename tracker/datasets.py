"""Readers for single-object-tracking footage: GOT-10k, OTB (and DTB70), UAV123 and LaSOT layouts.

Every reader returns `Sequence` objects with the same shape, so evaluation, benchmarks, training and the
simulation harness never care where a clip came from:

- GOT-10k (the layout of ``../shared/data/sot``): ``<root>/<seq>/00000001.jpg ...``, ``groundtruth.txt``
  (one ``x,y,w,h`` line per frame, ``NaN,NaN,NaN,NaN`` when the target is absent), optional
  ``absence.label`` (one 0/1 per frame), optional ``meta_info.ini``, optional ``<root>/list.txt``.
- OTB: ``<root>/<Seq>/img/0001.jpg ...`` and ``groundtruth_rect.txt`` (comma, tab or space separated;
  ``groundtruth_rect.1.txt``/``.2.txt`` for sequences with two targets, read as ``<Seq>-1``/``<Seq>-2``).
- UAV123: ``<root>/data_seq/UAV123/<seq>/000001.jpg ...`` and ``<root>/anno/UAV123/<seq>.txt``. Split
  sequences (``bird1_2``) take frames from the parent folder using a ``uav123.json`` frame-range table
  (``<root>/uav123.json``, else the one the ``got10k`` package ships).
- LaSOT: ``<root>/<class>/<class>-<n>/img/00000001.jpg ...``, ``groundtruth.txt`` and the per-frame
  flags ``full_occlusion.txt`` / ``out_of_view.txt`` (one comma-separated line of 0/1); a frame flagged
  in either is absent. The class level may be missing (``<root>/<class>-<n>/``, as the test split ships).

A bad dataset is an error, never a silent skip: missing frames, a ground-truth line count that does not
match the frames, unparsable lines, negative sizes and an ``absence.label`` that disagrees with the NaN
rows all raise `DatasetError` naming the file (and line).
"""

from __future__ import annotations

import configparser
import importlib.util
import json
import logging
import math
import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
_SPLIT = re.compile(r"[,\t ]+")
_TRAILING_INDEX = re.compile(r"^(?P<base>.+)_(?P<index>\d+)$")


class DatasetError(Exception):
    """A dataset on disk is malformed or missing; the message names the file (and line)."""


PROJECT_ROOT = Path(__file__).resolve().parents[1]
#: The research clips beside the project on the developer machines (never committed).
SHARED_SOT = PROJECT_ROOT.parent / "shared" / "data" / "sot"
#: Environment variable naming where the project's own rendered set lives.
RENDERED_ENV = "TU3_RENDERED_DIR"
RENDERED_VERSION = "rendered-v1"  # bump when the renderer changes what it draws
_renderer: Callable[[Path], None] | None = None


def rendered_root() -> Path:
    """``$TU3_RENDERED_DIR``, else ``~/.cache/tu3-follow/rendered-v1`` (``$XDG_CACHE_HOME`` honoured)."""
    env = os.environ.get(RENDERED_ENV)
    if env:
        return Path(env).expanduser()
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "tu3-follow" / RENDERED_VERSION


def set_renderer(render: Callable[[Path], None] | None) -> None:
    """Install what renders the project's own set into a folder. The renderer lives in sim_harness,
    which sits above this package, so it hands itself down here when the command line loads it."""
    global _renderer
    _renderer = render


def default_dataset() -> Path:
    """The data set a command uses when none is named: ``../shared/data/sot`` when it is there, else
    the project's rendered set (`rendered_root`), rendered now if it is not there yet."""
    if SHARED_SOT.is_dir():
        return SHARED_SOT
    root = rendered_root()
    if (root / "list.txt").is_file():
        return root
    if _renderer is None:
        raise DatasetError(
            f"no ../shared/data/sot and no rendered set at {root}: make one with "
            f"`tu3-follow dataset render --out {root}`, or name a folder"
        )
    log.warning("no ../shared/data/sot here: rendering the project's own data set into %s (once, about a minute)", root)
    _renderer(root)
    return root


def default_help() -> str:
    """The words every command's data-set option uses for its default."""
    return f"default: ../shared/data/sot when present, else the project's rendered set ({rendered_root()}, made on first use)"


@dataclass(frozen=True, eq=False)
class Sequence:
    """One annotated clip.

    `boxes` is (N, 4) float64 x, y, w, h in pixels with NaN rows where the target is absent; `absent` is
    the matching (N,) bool mask. Arrays are made read-only so a shared Sequence cannot be edited by one
    consumer behind another's back.
    """

    name: str
    frame_paths: tuple[Path, ...]
    boxes: np.ndarray
    absent: np.ndarray
    meta: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float64)
        absent = np.asarray(self.absent, dtype=bool)
        n = len(self.frame_paths)
        if boxes.shape != (n, 4):
            raise DatasetError(f"sequence {self.name}: boxes shape {boxes.shape} does not match {n} frames")
        if absent.shape != (n,):
            raise DatasetError(f"sequence {self.name}: absent shape {absent.shape} does not match {n} frames")
        boxes = boxes.copy()
        absent = absent.copy()
        boxes.setflags(write=False)
        absent.setflags(write=False)
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "absent", absent)
        object.__setattr__(self, "frame_paths", tuple(Path(p) for p in self.frame_paths))

    def __len__(self) -> int:
        return len(self.frame_paths)

    @property
    def source_clip(self) -> str:
        """The clip this sequence was made from: its own name, or for a copy built by tracker/testset.py
        (``<clip>_cut``, ``<clip>_pan``) its ``testset_clip`` meta field. The fixed split judges this name,
        so a copy of a test video is test data under any folder name."""
        return self.meta.get("testset_clip", self.name)

    def first_present(self) -> int:
        """Index of the first frame where the target is visible (where a tracker is initialised)."""
        present = np.flatnonzero(~self.absent)
        if present.size == 0:
            raise DatasetError(f"sequence {self.name}: the target is absent in every frame")
        return int(present[0])

    def read_frame(self, i: int) -> np.ndarray:
        """Frame `i` as a BGR uint8 array (what every tracker takes)."""
        if not 0 <= i < len(self.frame_paths):
            raise DatasetError(f"sequence {self.name}: frame index {i} out of range 0..{len(self) - 1}")
        path = self.frame_paths[i]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"{path}: cannot read image (missing, truncated or not an image)")
        return image

    def head(self, n: int) -> Sequence:
        """The first `n` frames (for quick runs: ``--max-frames``)."""
        if n <= 0:
            raise DatasetError(f"sequence {self.name}: head length must be positive, got {n}")
        if n >= len(self):
            return self
        return Sequence(self.name, self.frame_paths[:n], self.boxes[:n], self.absent[:n], dict(self.meta))


# ---------------------------------------------------------------------------------------------------
# File parsers


def read_boxes(path: Path) -> np.ndarray:
    """Parse a ground-truth file: one x,y,w,h per line, comma/tab/space separated, NaN rows = absent.

    Blank lines at the end are tolerated (editors add them); anywhere else they are an error, because a
    dropped line would shift every later box by one frame.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ground truth ({exc.strerror or exc})") from exc
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    rows: list[list[float]] = []
    for lineno, line in enumerate(lines, start=1):
        fields = [f for f in _SPLIT.split(line.strip()) if f]
        if len(fields) != 4:
            raise DatasetError(f"{path}:{lineno}: expected 4 numbers x,y,w,h, got {line.strip()!r}")
        try:
            values = [float(f) for f in fields]
        except ValueError as exc:
            raise DatasetError(f"{path}:{lineno}: unparsable number in {line.strip()!r}") from exc
        nans = sum(math.isnan(v) for v in values)
        if nans not in (0, 4):
            raise DatasetError(f"{path}:{lineno}: partly NaN box {line.strip()!r} (absent = all four NaN)")
        if nans == 0:
            if not all(math.isfinite(v) for v in values):
                raise DatasetError(f"{path}:{lineno}: infinite value in {line.strip()!r}")
            if values[2] < 0 or values[3] < 0:
                raise DatasetError(f"{path}:{lineno}: negative width or height in {line.strip()!r}")
        rows.append(values)
    if not rows:
        raise DatasetError(f"{path}: ground truth is empty")
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def read_absence(path: Path, boxes: np.ndarray) -> np.ndarray:
    """Read ``absence.label`` (one 0/1 per frame) and check it agrees with the NaN rows of `boxes`."""
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read absence labels ({exc.strerror or exc})") from exc
    while lines and not lines[-1].strip():
        lines.pop()
    if len(lines) != len(boxes):
        raise DatasetError(f"{path}: {len(lines)} lines but the ground truth has {len(boxes)}")
    nan_rows = np.isnan(boxes).all(axis=1)
    flags = np.zeros(len(lines), dtype=bool)
    for lineno, line in enumerate(lines, start=1):
        value = line.strip()
        if value not in ("0", "1"):
            raise DatasetError(f"{path}:{lineno}: expected 0 or 1, got {value!r}")
        flags[lineno - 1] = value == "1"
        if flags[lineno - 1] != nan_rows[lineno - 1]:
            state = "absent" if flags[lineno - 1] else "present"
            box = "NaN" if nan_rows[lineno - 1] else "a box"
            raise DatasetError(f"{path}:{lineno}: label says {state} but groundtruth line {lineno} has {box}")
    return flags


def read_meta(path: Path) -> dict[str, str]:
    """Read ``meta_info.ini`` (``[METAINFO]`` then ``key: value`` lines) into a flat dict."""
    parser = configparser.ConfigParser(interpolation=None)
    try:
        parser.read_string(path.read_text(encoding="utf-8-sig"), source=str(path))
    except (OSError, configparser.Error) as exc:
        raise DatasetError(f"{path}: cannot parse meta info ({exc})") from exc
    meta: dict[str, str] = {}
    for section in parser.sections():
        meta.update(parser[section])
    return meta


def list_frames(folder: Path) -> list[Path]:
    """Image files of a folder in frame order, checking the numbering has no gaps.

    Frames are named by number (``00000001.jpg``, ``0001.jpg``); a gap means a missing file, which is
    reported by the name it should have had.
    """
    if not folder.is_dir():
        raise DatasetError(f"{folder}: frame folder does not exist")
    frames = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    if not frames:
        raise DatasetError(f"{folder}: no image files")
    numbered: list[tuple[int, Path]] = []
    for p in frames:
        if not p.stem.isdigit():
            raise DatasetError(f"{p}: frame file name is not a number")
        numbered.append((int(p.stem), p))
    numbered.sort()
    first = numbered[0][0]
    for expected, (number, path) in enumerate(numbered, start=first):
        if number != expected:
            missing = f"{expected:0{len(path.stem)}d}{path.suffix}"
            raise DatasetError(f"{folder / missing}: missing frame (numbering jumps to {path.name})")
    return [p for _, p in numbered]


def _check_counts(frames: list[Path], gt_path: Path, boxes: np.ndarray, folder: Path) -> None:
    if len(frames) != len(boxes):
        raise DatasetError(
            f"{gt_path}: {len(boxes)} ground-truth lines but {len(frames)} frames in {folder} "
            f"(line {min(len(frames), len(boxes)) + 1} has no partner)"
        )


def _filter_names(available: list[str], names: Iterable[str] | None, where: Path) -> list[str]:
    if names is None:
        return available
    wanted = list(names)
    unknown = [n for n in wanted if n not in available]
    if unknown:
        raise DatasetError(f"{where}: no sequence named {', '.join(unknown)} (have: {', '.join(available)})")
    return wanted


# ---------------------------------------------------------------------------------------------------
# GOT-10k


def load_got10k_sequence(seq_dir: Path | str) -> Sequence:
    """One GOT-10k sequence folder."""
    seq_dir = Path(seq_dir)
    gt_path = seq_dir / "groundtruth.txt"
    if not gt_path.is_file():
        raise DatasetError(f"{gt_path}: missing ground truth")
    boxes = read_boxes(gt_path)
    frames = list_frames(seq_dir)
    _check_counts(frames, gt_path, boxes, seq_dir)
    absence_path = seq_dir / "absence.label"
    absent = read_absence(absence_path, boxes) if absence_path.is_file() else np.isnan(boxes).all(axis=1)
    meta_path = seq_dir / "meta_info.ini"
    meta = read_meta(meta_path) if meta_path.is_file() else {}
    return Sequence(seq_dir.name, tuple(frames), boxes, absent, meta)


def split_of(seq_dir: Path) -> str | None:
    """The ``split`` a clip's ``meta_info.ini`` names (``train``, ``validation``, ``test``), if any."""
    meta_path = seq_dir / "meta_info.ini"
    if not meta_path.is_file():
        return None
    return read_meta(meta_path).get("split")


def got10k_names(root: Path) -> list[str]:
    """Sequence names of a GOT-10k root: ``list.txt`` when present, else the folders with ground truth."""
    list_path = root / "list.txt"
    if list_path.is_file():
        names = [line.strip() for line in list_path.read_text(encoding="utf-8-sig").splitlines()]
        names = [n for n in names if n]
        for lineno, name in enumerate(names, start=1):
            if not (root / name).is_dir():
                raise DatasetError(f"{list_path}:{lineno}: sequence folder {root / name} does not exist")
        return names
    return sorted(p.name for p in root.iterdir() if (p / "groundtruth.txt").is_file())


def load_got10k(root: Path | str, names: Iterable[str] | None = None) -> list[Sequence]:
    """All (or the named) sequences of a GOT-10k-layout root."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder does not exist")
    selected = _filter_names(got10k_names(root), names, root)
    if not selected:
        raise DatasetError(f"{root}: no GOT-10k sequences (no list.txt, no folder with groundtruth.txt)")
    return [load_got10k_sequence(root / n) for n in selected]


# ---------------------------------------------------------------------------------------------------
# OTB


def load_otb(root: Path | str, names: Iterable[str] | None = None) -> list[Sequence]:
    """OTB layout: ``<Seq>/img/*.jpg`` with ``groundtruth_rect.txt`` (or ``.1.txt``/``.2.txt``)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder does not exist")
    found: dict[str, tuple[Path, Path]] = {}
    for seq_dir in sorted(p for p in root.iterdir() if (p / "img").is_dir()):
        gts = sorted(seq_dir.glob("groundtruth_rect*.txt"))
        if not gts:
            raise DatasetError(f"{seq_dir / 'groundtruth_rect.txt'}: missing ground truth")
        for gt in gts:
            suffix = gt.name[len("groundtruth_rect") : -len(".txt")].strip(".")
            name = f"{seq_dir.name}-{suffix}" if suffix else seq_dir.name
            found[name] = (seq_dir, gt)
    selected = _filter_names(sorted(found), names, root)
    if not selected:
        raise DatasetError(f"{root}: no OTB sequences (no folder with img/ and groundtruth_rect.txt)")
    sequences = []
    for name in selected:
        seq_dir, gt = found[name]
        boxes = read_boxes(gt)
        frames = list_frames(seq_dir / "img")
        _check_counts(frames, gt, boxes, seq_dir / "img")
        sequences.append(Sequence(name, tuple(frames), boxes, np.isnan(boxes).all(axis=1), {"layout": "otb"}))
    return sequences


# ---------------------------------------------------------------------------------------------------
# UAV123


def _uav_base(root: Path) -> Path:
    """The UAV123 root is the folder holding both ``data_seq`` and ``anno``."""
    if (root / "data_seq").is_dir() and (root / "anno").is_dir():
        return root
    raise DatasetError(f"{root}: not a UAV123 root (needs data_seq/ and anno/ folders)")


def _uav_ranges(root: Path) -> dict[str, dict[str, object]] | None:
    """Frame ranges of split sequences: ``<root>/uav123.json``, else the table shipped with ``got10k``."""
    candidates = [root / "uav123.json"]
    spec = importlib.util.find_spec("got10k")
    if spec is not None and spec.origin:
        candidates.append(Path(spec.origin).parent / "datasets" / "uav123.json")
    for path in candidates:
        if path.is_file():
            try:
                table = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError) as exc:
                raise DatasetError(f"{path}: cannot parse UAV123 frame ranges ({exc})") from exc
            ranges = table.get("UAV123", table)
            if isinstance(ranges, dict):
                return ranges
            raise DatasetError(f"{path}: expected an object of sequence frame ranges")
    return None


def load_uav123(root: Path | str, names: Iterable[str] | None = None) -> list[Sequence]:
    """UAV123 layout: ``data_seq/UAV123/<seq>/`` frames and ``anno/UAV123/<seq>.txt`` ground truth."""
    root = _uav_base(Path(root))
    anno_dir = root / "anno" / "UAV123"
    frames_root = root / "data_seq" / "UAV123"
    if not anno_dir.is_dir():
        raise DatasetError(f"{anno_dir}: missing annotation folder")
    available = sorted(p.stem for p in anno_dir.glob("*.txt"))
    selected = _filter_names(available, names, anno_dir)
    if not selected:
        raise DatasetError(f"{anno_dir}: no annotation files")
    ranges: dict[str, dict[str, object]] | None = None
    sequences = []
    for name in selected:
        gt = anno_dir / f"{name}.txt"
        boxes = read_boxes(gt)
        folder = frames_root / name
        if folder.is_dir():
            frames = list_frames(folder)
        else:
            match = _TRAILING_INDEX.match(name)
            parent = frames_root / match.group("base") if match else folder
            if not parent.is_dir():
                raise DatasetError(f"{folder}: frame folder does not exist (for {gt})")
            if ranges is None:
                ranges = _uav_ranges(root)
            entry = (ranges or {}).get(name)
            if not isinstance(entry, dict):
                raise DatasetError(
                    f"{gt}: split sequence {name} needs its frame range in {root / 'uav123.json'} "
                    '({"UAV123": {"<seq>": {"start_frame": a, "end_frame": b, "folder_name": "<dir>"}}})'
                )
            try:
                start, end = int(str(entry["start_frame"])), int(str(entry["end_frame"]))
                parent = frames_root / str(entry.get("folder_name", parent.name))
            except (KeyError, ValueError) as exc:
                raise DatasetError(f"frame range of {name}: needs integer start_frame/end_frame") from exc
            all_frames = {int(p.stem): p for p in list_frames(parent)}
            missing = [i for i in range(start, end + 1) if i not in all_frames]
            if missing:
                raise DatasetError(f"{parent / f'{missing[0]:06d}.jpg'}: missing frame of {name}")
            frames = [all_frames[i] for i in range(start, end + 1)]
            folder = parent
        _check_counts(frames, gt, boxes, folder)
        sequences.append(
            Sequence(name, tuple(frames), boxes, np.isnan(boxes).all(axis=1), {"layout": "uav123"})
        )
    return sequences


# ---------------------------------------------------------------------------------------------------
# LaSOT


def _is_lasot_sequence(folder: Path) -> bool:
    return (folder / "img").is_dir() and (folder / "groundtruth.txt").is_file()


def _lasot_dirs(root: Path) -> list[Path]:
    """Sequence folders under `root`: the root itself, its children, or its grandchildren (class level)."""
    if _is_lasot_sequence(root):
        return [root]
    found: list[Path] = []
    for child in sorted(p for p in root.iterdir() if p.is_dir()):
        if _is_lasot_sequence(child):
            found.append(child)
        else:
            found.extend(sorted(g for g in child.iterdir() if g.is_dir() and _is_lasot_sequence(g)))
    return found


def read_flags(path: Path, n: int) -> np.ndarray:
    """A LaSOT flag file (``full_occlusion.txt``, ``out_of_view.txt``): `n` values 0/1, comma or line separated."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    values = [v for v in _SPLIT.split(text.replace("\n", ",").strip()) if v]
    if len(values) != n:
        raise DatasetError(f"{path}: {len(values)} flags but the ground truth has {n} lines")
    if any(v not in ("0", "1") for v in values):
        raise DatasetError(f"{path}: expected only 0 and 1")
    return np.array([v == "1" for v in values], dtype=bool)


def load_lasot(root: Path | str, names: Iterable[str] | None = None) -> list[Sequence]:
    """LaSOT layout: ``<class>/<class>-<n>/img/`` frames, ``groundtruth.txt`` and the absence flags."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder does not exist")
    dirs = {d.name: d for d in _lasot_dirs(root)}
    selected = _filter_names(sorted(dirs), names, root)
    if not selected:
        raise DatasetError(f"{root}: no LaSOT sequences (no <class>-<n>/ folder with img/ and groundtruth.txt)")
    sequences = []
    for name in selected:
        seq_dir = dirs[name]
        gt = seq_dir / "groundtruth.txt"
        boxes = read_boxes(gt)
        frames = list_frames(seq_dir / "img")
        _check_counts(frames, gt, boxes, seq_dir / "img")
        absent = np.isnan(boxes).all(axis=1)
        for flag_file in ("full_occlusion.txt", "out_of_view.txt"):
            if (seq_dir / flag_file).is_file():
                absent = absent | read_flags(seq_dir / flag_file, len(boxes))
        boxes = boxes.copy()
        boxes[absent] = np.nan
        sequences.append(Sequence(name, tuple(frames), boxes, absent, {"layout": "lasot"}))
    return sequences


# ---------------------------------------------------------------------------------------------------
# Auto-detection


def detect_layout(root: Path) -> str:
    """``got10k-seq`` (one sequence folder), ``got10k``, ``otb``, ``uav123`` or ``lasot``."""
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder does not exist")
    if (root / "data_seq").is_dir() and (root / "anno").is_dir():
        return "uav123"
    if _is_lasot_sequence(root):  # frames in img/ beside groundtruth.txt: LaSOT, not GOT-10k
        return "lasot"
    if (root / "groundtruth.txt").is_file():
        return "got10k-seq"
    if (root / "list.txt").is_file():
        return "got10k"
    subdirs = [p for p in root.iterdir() if p.is_dir()]
    if any(_is_lasot_sequence(p) for p in subdirs):
        return "lasot"
    if any((p / "groundtruth.txt").is_file() for p in subdirs):
        return "got10k"
    if any((p / "img").is_dir() for p in subdirs):
        return "otb"
    if any(_is_lasot_sequence(g) for p in subdirs for g in p.iterdir() if g.is_dir()):
        return "lasot"
    raise DatasetError(
        f"{root}: unknown dataset layout (expected GOT-10k <seq>/groundtruth.txt, OTB <Seq>/img/, "
        "UAV123 data_seq/ + anno/, or LaSOT <class>/<class>-<n>/img/)"
    )


def open_dataset(root: Path | str, names: Iterable[str] | None = None) -> list[Sequence]:
    """Load whatever tracking dataset lives at `root`, detecting its layout."""
    root = Path(root)
    layout = detect_layout(root)
    log.debug("dataset %s: %s layout", root, layout)
    if layout == "got10k-seq":
        seq = load_got10k_sequence(root)
        _filter_names([seq.name], names, root)
        return [seq]
    loaded = load_foreign_layout(layout, root, names)
    return loaded if loaded is not None else load_got10k(root, names)


def load_foreign_layout(layout: str, root: Path, names: Iterable[str] | None = None) -> list[Sequence] | None:
    """The sequences of a UAV123, OTB or LaSOT folder; None for any other layout (the caller's GOT-10k kind)."""
    loaders = {"uav123": load_uav123, "otb": load_otb, "lasot": load_lasot}
    return loaders[layout](root, names) if layout in loaders else None
