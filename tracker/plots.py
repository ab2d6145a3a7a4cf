"""The success plot (share of frames above each IoU threshold), one line per tracker; the robust
protocol's runs plot (AO of every run per video, success curves with bands); a run's timeline
(tracker/trace.py: IoU, objectness and the patch similarity per frame, absences shaded).

matplotlib is imported inside the function with the Agg backend, so importing this module (and the CLI)
stays cheap and works on a headless Pi.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tracker.metrics import THRESHOLDS


class TracedFrame(Protocol):
    """What the timeline reads of one frame of a trace (tracker/trace.py's FrameTrace has it)."""

    @property
    def frame(self) -> int: ...
    @property
    def absent(self) -> bool: ...
    @property
    def present(self) -> bool: ...
    @property
    def iou(self) -> float: ...
    @property
    def objectness(self) -> float: ...
    @property
    def patch_similarity(self) -> float | None: ...
    @property
    def identity(self) -> float | None: ...
    @property
    def identity_bar(self) -> float | None: ...
    @property
    def refusal(self) -> str: ...


class PlotError(RuntimeError):
    """The plot could not be drawn or written (matplotlib missing, unwritable path)."""


def _pyplot(what: str) -> Any:
    """matplotlib.pyplot on the Agg backend; PlotError says which extra to install when it is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # matplotlib is in the 'plots'/'dev' extras
        raise PlotError(f"{what} needs matplotlib (pip install 'tu3-follow[plots]')") from exc
    return plt


def _save(fig: Any, out_path: Path | str) -> Path:
    """Write `fig` as a PNG (folders made as needed); PlotError names the path it could not write."""
    path = Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path, format="png")
    except OSError as exc:
        raise PlotError(f"{path}: cannot write plot ({exc})") from exc
    return path


def success_plot(
    curves: Mapping[str, Sequence[float] | np.ndarray],
    out_path: Path,
    *,
    title: str = "Success plot",
) -> Path:
    """Write a PNG with one success curve per tracker, labelled with its AUC, best first."""
    plt = _pyplot("the success plot")
    ranked = sorted(
        ((name, np.asarray(curve, dtype=np.float64)) for name, curve in curves.items()),
        key=lambda item: -float(np.nanmean(item[1])) if np.isfinite(item[1]).any() else 0.0,
    )
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=100)
    try:
        for name, curve in ranked:
            if curve.shape != THRESHOLDS.shape:
                raise PlotError(f"curve of {name} has {curve.size} points, expected {THRESHOLDS.size}")
            ax.plot(THRESHOLDS, curve, linewidth=2, label=f"{name} [AUC {np.mean(curve):.3f}]")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("overlap threshold (IoU with the ground truth)")
        ax.set_ylabel("success rate (share of frames)")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if ranked:
            ax.legend(loc="upper right")
        return _save(fig, out_path)
    finally:
        plt.close(fig)


def runs_plot(
    videos: Sequence[str],
    dots: Mapping[str, Mapping[str, Sequence[float]]],
    bands: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    out_path: Path,
    *,
    title: str = "Robust protocol",
    band_label: str = "min-max over variants",
) -> Path:
    """Write the robust protocol's PNG: left, per video, every run's AO as a dot per tracker (jittered
    sideways per tracker, the mean as a bar), so spread and outliers show at a glance; right, each
    tracker's pooled success curve with a band (`bands[label]` = (curve, low, high))."""
    plt = _pyplot("the runs plot")
    labels = list(dots)
    colours = [plt.get_cmap("tab10")(i) for i in range(10)]
    width = max(7.0, 0.5 * len(videos) * max(1, len(labels)) ** 0.5 + 2.0)
    fig, (ax, ax2) = plt.subplots(
        1, 2, figsize=(width + 5.0, 5.6), dpi=100, gridspec_kw={"width_ratios": [width, 5.0]}
    )
    try:
        rng = np.random.default_rng(0)
        slot = 0.8 / max(1, len(labels))
        for k, label in enumerate(labels):
            colour = colours[k % len(colours)]
            for v, video in enumerate(videos):
                aos = np.asarray(dots[label].get(video, ()), dtype=np.float64)
                aos = aos[np.isfinite(aos)]
                if not aos.size:
                    continue
                centre = v - 0.4 + slot * (k + 0.5)
                xs = centre + rng.uniform(-0.3, 0.3, size=aos.size) * slot
                ax.scatter(xs, aos, s=14, color=colour, alpha=0.75, edgecolors="none",
                           label=label if v == 0 else None)
                ax.hlines(float(aos.mean()), centre - slot * 0.45, centre + slot * 0.45, color=colour, linewidth=2)
        for v in range(1, len(videos)):
            ax.axvline(v - 0.5, color="0.85", linewidth=0.8)
        ax.set_xticks(range(len(videos)))
        ax.set_xticklabels(list(videos), rotation=35, ha="right", fontsize=8)
        ax.set_xlim(-0.5, len(videos) - 0.5)
        ax.set_ylim(-0.02, 1.14)  # room above 1 for the legend, so it hides no dot
        ax.set_yticks(np.linspace(0.0, 1.0, 6))
        ax.set_ylabel("AO of one run (dots), mean over the video's runs (bar)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
        if labels:
            ax.legend(loc="upper left", fontsize=8, ncol=min(4, len(labels)), markerscale=1.5)
        for k, (label, (curve, low, high)) in enumerate(bands.items()):
            colour = colours[k % len(colours)]
            curve, low, high = (np.asarray(a, dtype=np.float64) for a in (curve, low, high))
            if curve.shape != THRESHOLDS.shape:
                raise PlotError(f"curve of {label} has {curve.size} points, expected {THRESHOLDS.size}")
            ax2.fill_between(THRESHOLDS, low, high, color=colour, alpha=0.18, linewidth=0)
            ax2.plot(THRESHOLDS, curve, color=colour, linewidth=2, label=f"{label} [AUC {np.mean(curve):.3f}]")
        ax2.set_xlim(0, 1)
        ax2.set_ylim(0, 1.02)
        ax2.set_xlabel("overlap threshold (IoU)")
        ax2.set_ylabel("success rate, all runs pooled")
        ax2.set_title(f"success (band: {band_label})", fontsize=10)
        ax2.grid(True, alpha=0.3)
        if bands:
            ax2.legend(loc="lower left", fontsize=8)
        fig.tight_layout()
        return _save(fig, out_path)
    finally:
        plt.close(fig)


def trace_plot(rows: Sequence[TracedFrame], out_path: Path, *, title: str = "One run, frame by frame") -> Path:
    """Write a run's timeline (tracker/trace.py): on top, per frame, the IoU of the reported box
    (0 when the target was called absent), objectness, the patch similarity of the box and (when the
    identity check is on) its cosine with the operator's view against the check's bar, with the
    annotated absences shaded; below, the verdict as a strip (present green, absent grey, present
    while annotated absent or on nothing of the target red) and the re-lock gate's refusals as ticks."""
    plt = _pyplot("the trace plot")
    if not rows:
        raise PlotError("nothing to plot: the trace has no frame after the start")
    frames = np.array([r.frame for r in rows])
    fig, (ax, strip) = plt.subplots(2, 1, figsize=(min(max(8.0, len(rows) / 25.0), 24.0), 4.8), dpi=100, sharex=True,
                                    gridspec_kw={"height_ratios": [4, 1]})
    try:
        for r in rows:
            if r.absent:
                ax.axvspan(r.frame - 0.5, r.frame + 0.5, color="0.88", linewidth=0)
        shown = np.array([np.nan if r.absent else (r.iou if r.present else 0.0) for r in rows])
        ax.plot(frames, shown, color="tab:blue", linewidth=1.6, label="IoU of the reported box (0: called absent)")
        ax.plot(frames, [r.objectness for r in rows], color="tab:orange", linewidth=1.0, label="objectness")
        sr = np.array([np.nan if r.patch_similarity is None else r.patch_similarity for r in rows])
        if np.isfinite(sr).any():
            ax.plot(frames, sr, color="tab:purple", linewidth=1.0, label="patch similarity Sr (0.5: as near the surround)")
        ident = np.array([np.nan if r.identity is None else r.identity for r in rows])
        if np.isfinite(ident).any():
            bar = np.array([np.nan if r.identity_bar is None else r.identity_bar for r in rows])
            ax.plot(frames, ident, color="tab:brown", linewidth=1.0, label="cosine with the operator's view")
            ax.plot(frames, bar, color="tab:brown", linewidth=0.8, linestyle="--", label="identity bar")
        ax.set_ylim(-0.02, 1.12)
        ax.set_ylabel("0..1")
        ax.set_title(f"{title} (grey: annotated absent)", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
        colours = ["tab:red" if r.present and (r.absent or r.iou <= 0.0) else ("tab:green" if r.present else "0.7")
                   for r in rows]
        strip.bar(frames, np.ones(len(rows)), width=1.0, color=colours, linewidth=0)
        refused = [r.frame for r in rows if r.refusal and not r.present]
        if refused:
            strip.plot(refused, np.full(len(refused), 1.15), "|", color="k", markersize=6)
        strip.set_ylim(0, 1.3)
        strip.set_yticks([])
        strip.set_xlabel("frame; verdict: green present, grey absent, red present off the target; tick: a detection refused",
                         fontsize=8)
        fig.tight_layout()
        return _save(fig, out_path)
    finally:
        plt.close(fig)
