"""Every knob of the BOBBY2 runtime in one typed, frozen, validated object.

The model's own settings (β_max, context factor, crop sizes, head type) travel inside the ONNX files
(`tracker.model_io.ModelSpec`); `beta_max` and `context_amount` here default to None = "take them from
the model", so a user only overrides them on purpose. Everything else is a run-time heuristic of the
paper (ξ refresh, η dropping) or of later Siamese trackers (SiamRPN++/NanoTrack post-processing,
DaSiamRPN-style widening search when the target is lost).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from tracker.base import TrackerError
from tracker.settings import typed_value


class Bobby2ParamsError(TrackerError):
    """A BOBBY2 parameter is out of range; the message names it."""


@dataclass(frozen=True)
class Bobby2Params:
    """Run-time parameters of `Bobby2Tracker` (defaults are the shipped, flown settings)."""

    model: Path | None = None
    """Model stem, e.g. tracker/models/bobby2_pi (files <stem>.exemplar.onnx and <stem>.track.onnx)."""

    threads: int = 1
    """onnxruntime intra-op threads per session (FACTS: 1 thread was fastest on 2 shared cores)."""

    # --- exemplar buffer (paper section 3.1) ---
    xi: int = 10
    """Refresh interval ξ: a new exemplar is considered after this many tracked frames; 0 = never refresh."""
    beta_max: int | None = None
    """Buffer slots β_max actually used; None = the model's β. May be smaller than the model's, never larger."""
    anchor_slots: int = 2
    """Buffer slots that hold the operator's init exemplar for good (1..β_max); refreshes rotate
    through the rest. The shipped fusion is a mean over the filled slots, so this is the weight of
    the one view known to be the target: 2 of 4 here (1 = the paper's pinned slot 0, 1 of 4).
    Measured (issue 13) on the 33 non-test clips, confidently-wrong frames (wrong_lock): 1 slot
    0.043, never refreshing (xi=0) 0.034, 2 slots 0.015, 3 slots 0.017; validation AO 0.683, 0.672,
    0.684, 0.671. A refreshed view taken around a box that has begun to slide onto a neighbour
    (otb_Bolt's runners, group1_3's walkers) outvoted the operator's 3 to 1 and dragged the map
    after the neighbour; at 2 of 4 it cannot, while car16_1 keeps what refreshing gives it (0.620
    vs 0.491 never refreshed)."""
    refresh_obj_threshold: float = 0.8
    """Refresh only from a frame whose objectness is at least this (the paper's confident frames)."""
    refresh_peak_threshold: float = 0.5
    """...and whose response-map peak (map head) is at least this, so a blurred or ambiguous frame is skipped."""

    # --- frame dropping (paper section 3.3) ---
    eta: int | None = None
    """Drop every η-th frame (return the constant-velocity prediction); None or 0 = off; η >= 2."""
    drop_budget_ms: float | None = None
    """Adaptive dropping: when the previous tracked frame took longer than this, drop the next one. None = off."""
    drop_after_refresh: bool = False
    """Drop the frame after a buffer refresh, so the exemplar graph's extra run costs no time on
    average (the paper's trick: one forward pass per frame)."""
    max_consecutive_drops: int = 1
    """Never drop more than this many frames in a row (the prediction drifts; the network must look again)."""

    # --- presence / objectness ---
    presence_threshold: float = 0.5
    """score (objectness probability) >= this -> present."""
    relock_threshold: float | None = None
    """A lost target is re-locked only at objectness >= this (None = presence_threshold): a whole-frame
    search sees more look-alikes than a normal window, so a stricter bar here avoids locking onto one."""

    # --- re-lock gate (a detection while lost must pass all of these before `present` is True again) ---
    relock_confirm: int = 3
    """Consecutive agreeing close looks (each passing the motion and appearance checks) needed to
    re-lock after a loss; 1 = the first one re-locks. A one-frame objectness spike on clutter or a
    look-alike seen in passing does not steer the drone (before the gate, on the follow flight, a
    single 0.97 spike on a background patch re-locked and refreshed the buffer with it). Measured
    cost: 2 frames per re-lock; alone (no motion check) it did not keep the occlusion flight off
    its look-alike. The motion check does the measured work; this and the appearance check are
    the guards against what it lets through."""
    relock_agree: float = 1.0
    """Two detections agree when their centres are within this many target sizes (longest side of the
    belief) of each other."""
    relock_motion_base: float | None = 1.0
    """Motion plausibility: a candidate must lie within (base + speed * lost seconds) target sizes
    (the belief's longest side) of the last tracked centre; None = no motion check. The base covers
    the box jitter and the frames the tracker needed to notice the loss. Measured: 2.0 let the
    occlusion flight's look-alike (2.8 sizes away) in after 33 lost frames; 1.0 kept it out."""
    relock_motion_speed: float = 0.75
    """Target sizes per second the plausible disc grows: the target's top image speed plus the
    camera's own turn while the app coasts. 0.75 is a brisk walk of a person measured by height
    (1.3 m/s for 1.75 m). Measured on the follow flight (twin 6.2 sizes away, the target re-emerging
    3 sizes away after 3.7 s): at 15 fps 0.75/s passes and at 10 fps too; as 0.05 per frame fixed
    (0.5/s at 10 fps) the target outran the disc at 10 fps and the twin was locked 8.8 s later."""
    frame_rate: float = 15.0
    """Frames per second the tracker is fed (the app's tracking rate; the sim's camera runs at 15):
    turns `relock_motion_speed` into a per-frame growth. The tracker sees frames, not clocks."""
    relock_appearance: float | None = 0.85
    """Appearance check: the candidate's exemplar features must have a cosine similarity with the
    target's buffered views of at least this fraction of the bar calibrated from the tracker's own
    history (see `relock_quantile`); None = no appearance check. Costs one exemplar-graph run per
    close look at a candidate, nothing while tracking (refreshed exemplars are computed anyway) and
    four runs at init (jittered init crops seed the calibration). Measured on real footage: it
    refuses another car on the same road (car16_1's white car vs car16_2's red one), not a red cone
    for a red car, nor a twin (the follow flight's look-alike scores 0.67-0.69, the target 0.54-0.78)."""
    relock_buffer_views: bool = True
    """Compare the candidate with every buffered exemplar (its best match counts), not slot 0 alone:
    a target that changed while unseen still looks like its newest views. Measured on car16_1 cut
    to 30 frames of car16_2 and back: against slot 0 alone the returning white car scored 0.54-0.66
    under a bar of 0.67 and was not re-found within 30 frames; against the buffer it was re-found
    in 3 (the red car of car16_2 is refused either way). The bar stays calibrated on slot 0."""
    relock_quantile: float = 0.1
    """The calibrated bar is this quantile of the similarities seen between slot 0 and the
    confidently tracked target (jittered init crops, then every buffer refresh)."""
    relock_history: int = 64
    """Similarity samples kept for the calibration (the newest; the init jitters come first)."""

    # --- a wider second look on the frame the target seems to vanish ---
    wide_look: bool = True
    """On the frame objectness falls below the bar in the normal window while tracking, run the
    model's wide track graph (``<stem>.wide.onnx``: the same weights at a 255-px crop, NanoTrack's,
    the target at the same scale in a 1.34x wider window) on that frame before calling the target
    gone; a detection there must hold the target's colours (the colour check of `colour_gate`). A
    small target that jumped out of the 191-px window (camera shake, a turn, otb_Surfer's 31-px jump
    at 25 px size) is still in the wide one, where it used to be lost and held as "gone" for 20 frames.
    Measured on the 33 dev videos, 7 quick starts each (AMD EPYC with VNNI), minus without it: AO
    +0.011 [+0.001, +0.025], TPR +0.016 [+0.004, +0.035], TNR -0.006, wrong -0.002 [-0.018, +0.015].
    Also on every lost frame up to the patience: AO +0.014, TPR +0.027, TNR -0.23 (votlt_yamaha's
    absence: the wider window found other things); without the colour check AO +0.017, TNR -0.33.
    Costs a 255-px run (1.4x a normal one) on those frames only, about 1 % of tracked frames. With
    frame dropping on (η, `drop_budget_ms`), the frame after a wide-look detection is never dropped:
    the target has just jumped and its last velocity says little."""

    # --- colour: a second opinion independent of the network (tracker/bobby2/colour.py) ---
    colour_gate: bool = True
    """A re-lock candidate (also one after a short dip) must hold the operator's target's colours
    rather than its surround's (DAT-style object/surround likelihood from the init box): a patch of
    path or another person in other clothes is refused whatever its objectness. Off when the init
    box cannot be told from its surround by colour. Issue 26: `sim --scenario leaves-view` re-locked
    on a dirt path after the target left (objectness 0.5-0.6) and ended ENGAGED; with the gate it
    passes with both models. On the 33 dev videos, 7 starts each (robust protocol, AMD EPYC with
    VNNI), minus no gate: AO -0.000 [-0.004, +0.004], TPR -0.007 [-0.020, +0.002], TNR +0.024 (one
    video has absent frames), wrong -0.004 [-0.012, +0.001]. Measured and not kept: the
    same check as a veto while tracking (3 or 8 failing frames in a row -> absent) cost 0.12 AO and
    raised wrong to 0.10 (the init colours go stale as the target turns; the re-detection that
    followed found other things), and a colour "rescue" of objectness 0.15-0.3 frames gained at most
    0.007 TPR for 0.006 more wrong."""
    colour_bar_fraction: float = 0.5
    """A box passes the colour check at ring + fraction x (target - ring) of the init frame's scores."""

    # --- patches: is the box still the target or the scene it slid onto (tracker/bobby2/patches.py) ---
    patch_check: bool = True
    """TLD's nearest-neighbour patch model judges the box: `patch_drift_frames` tracked frames in a
    row whose relative similarity is below `patch_bar` end the track (the box slid onto the scene
    or a look-alike as the target left the view, objectness still 0.9-1.0), and those boxes become
    negatives; a re-lock candidate while lost no longer than `redetect_patience` must reach the bar
    (else the box just let go is re-locked as a dip). Measured 25 Dec on the 97 dev videos with
    their cut and pan-away copies, 7 quick starts (AMD EPYC with VNNI), minus off: AO +0.004
    [-0.001, +0.009], TPR -0.001 [-0.007, +0.006], **TNR +0.048 [+0.011, +0.098]**, wrong -0.004
    [-0.012, +0.000]; clips as they are AO +0.000, cut copies +0.005, pan copies +0.006
    (otb_Surfer_pan +0.14, Crossing_cut +0.13, building4_pan +0.08; truck4_2_cut -0.07). Variants
    measured and not kept (same protocol): moving the belief back to where the box was last the
    target (truck4_2's 7-px truck moved on and fell outside the motion disc: TPR -0.009), judging
    every re-lock candidate (the target refused for good after a false drift: TPR -0.010), learning
    only from boxes at Sr >= 0.5 (the model went stale as wakeboard7's rider grew from 4 to 18 px:
    TPR -0.008), 8 drift frames or a bar of 0.43 (TNR +0.042 / +0.039, TPR no better)."""
    id_check: float = 0.9
    """The identity check (tracker/bobby2/identity.py; 0 = off, needs `patch_check`): every
    `id_every`-th tracked frame the exemplar graph runs on the reported box, and a box whose pooled
    central features have a cosine with the operator's view below this x the 10 % quantile of its
    history (jittered init views, refresh views, remembered boxes) is doubted like a box below
    `patch_bar`: `patch_drift_frames` doubted frames in a row end the track. It catches a box that
    moved onto a look-alike, which passes objectness, colours and patches (group1_1_pan as-is: 230 of
    444 present frames on another walker without it). Measured 25 Dec on the 97 dev videos, 7 quick
    starts (AMD EPYC with VNNI), as shipped (`id_follow = 5`, `id_recent = 0.9`), minus off: AO
    +0.002 [-0.003, +0.008], TPR +0.003 [-0.003, +0.011], **TNR +0.020 [+0.008, +0.034]** (0.856 ->
    0.876), wrong -0.001 [-0.006, +0.002]. 0.8x: TNR +0.005; 0.95x: TPR -0.053. Its cost: 11.5 MMAC a
    tracked frame on the track graph's 45.7 (+25 %)."""
    id_every: int = 1
    """Run the identity check every this-many-th frame; between runs its last verdict stands. Every
    second frame halves the cost for TNR +0.018 [+0.007, +0.031], TPR -0.003 (wakeboard7_cut -0.19
    against -0.12; both before `id_recent`): the knob for a Pi 4 that cannot keep up."""
    id_recent: float = 0.9
    """A box below the identity bar is doubted only if its cosine with the last remembered box (at
    most `id_follow` confident frames old) is below this too (0 = the bar alone): a look-alike is
    unlike the target a few frames ago, a target that grows or turns is not. wakeboard7 from 15
    starts lost 0.751 -> 0.697 to the bar alone (the rider grows 9 -> 15 px wide in 8 frames, its
    cosine with the operator's view 0.94 -> 0.80 while with the box 5 frames before it stays
    0.90-0.98; group1_1_pan's other walker: 0.84-0.88 against the box 5 frames before). Dev, minus the
    check off: AO +0.002 [-0.003, +0.008], TPR +0.003 [-0.003, +0.011], TNR +0.020 [+0.008, +0.034]
    (with the bar alone +0.001, +0.000, +0.021); wakeboard7_cut 0.646 -> 0.769 (off 0.770). 0.92:
    the same pooled figures, wakeboard7_cut 0.689."""
    id_follow: int = 5
    """Every this-many-th confidently tracked frame (the ones the patch model learns from) the box's
    cosine joins the bar's history, so the bar follows a target that grows or turns (0 = refresh views
    only: wakeboard7's rider, growing from 4 to 18 px, fell below the bar: AO 0.770 -> 0.693 with the
    check, 0.762 with 5; every frame let group1_1_pan's other walker in, every 10th TPR -0.003).
    The last remembered box is also `id_recent`'s reference."""
    patch_bar: float = 0.45
    """Relative similarity (0..1, 0.5 = as near the surround as the target) a box needs; also the
    bar a tracked box must reach to be learned from. Below it: 1.0 % of on-target frames, 49 % of
    held ones (patches.py's docstring)."""
    patch_drift_frames: int = 5
    """Consecutive tracked frames below `patch_bar` that end the track: a dip of a frame or two is a
    turn or a blur (watching the shipped runtime on the 97 dev videos, as-is starts, 3 frames in a
    row below the bar happened on 30 on-target frames, 5 on 9)."""

    # --- search geometry and map-head post-processing (SiamRPN++ / NanoTrack) ---
    context_amount: float | None = None
    """Context factor c of the square crop; None = the model's value."""
    penalty_k: float = 0.15
    """Scale/aspect change penalty exp(-(r*s - 1) * k)."""
    window_influence: float = 0.2
    """Weight of the cosine (Hanning) window against the penalised score map. NanoTrack's 0.455 pulls
    the box to the window's centre, and a small fast target runs out of a window only four of its
    widths across (uav123_wakeboard3's 9x16-px rider: 12 px a frame in a 39-px window). Measured on the
    33 dev videos, 7 quick starts each (AMD EPYC with VNNI), minus 0.455 in the same run: fp32 AO
    +0.006 [+0.001, +0.013], TPR +0.001, TNR -0.027 (votlt_yamaha alone), wrong -0.004; int8 AO +0.019
    [+0.005, +0.040], TPR +0.008, TNR +0.012, wrong -0.010 [-0.029, +0.003]. 0.25, 0.3 and 0.35 gave
    fp32 AO +0.003 to +0.006; otb_Bolt +0.09 and dtb70_Gull1 +0.08 at 0.3, truck4_1 -0.04 (a 4x3-px
    truck among look-alikes). The wide look uses the same weight; a widened re-detection window uses
    none (the target can be anywhere in it)."""
    size_lr: float = 0.37
    """Size smoothing learning rate (scaled by penalty * score of the chosen location)."""
    min_size: float = 4.0
    """Smallest box side (frame pixels) the tracker reports."""

    # --- re-detection (lost target) ---
    redetect_patience: int = 10
    """Lost frames searched at the normal size before widening (about 1 s at 10 fps): an objectness
    dip on hard frames must not blow the window up. Measured on the validation videos (which have no
    absent frames): widening at once lost a 4-pixel truck for good (truck4_1 AO 0.03); after 5 frames
    still 0.03; after 10 frames 0.51."""
    redetect_min_target_px: float = 32.0
    """Stop widening where the target would shrink below this many pixels in the search crop (the
    network cannot find it smaller) and scan the frame with that window instead, one position per
    frame; 0 = no limit (the window grows to the whole frame). Measured on car16_2 with a 30-frame cut
    to another scene (runtime before the re-lock gate): re-found 57 frames after its return at 12 px,
    10 at 40 px, 1 at 24 px. With the gate and the 191-px model of 01:13 UTC, 24 px kept the follow
    flight's target (15x37 px in a 270-px window) unseen until its twin became plausible (6 s);
    32 px re-found it (the 255-px model passes either way; validation AO identical at 24 and 32;
    the cut-away re-found after 4 frames (255 px) and 8 (191 px))."""
    redetect_growth: float = 1.5
    """Search side grows by this factor per lost frame (DaSiamRPN-LT style)..."""
    redetect_max_steps: int = 12
    """...for at most this many steps; the side is capped at the square covering the whole frame."""
    home_look: bool = True
    """While lost past the patience (the window widened, scanning, or confirming a far candidate),
    first look in the normal window at the last tracked position, and take a detection there over
    the far look: a target that comes back where it was lost is found at its trained scale there,
    not as a few pixels among look-alikes in a wide window (otb_CarScale's cut-away copy: the wide
    window's peak, a thing 60 px above the car, was confirmed and followed `present` to the end).
    A detection at home that the re-lock gate would refuse for its colours or its look does not hold
    the search (otb_Bolt_cut: stuck 20 frames on a runner the colour gate refused while Bolt ran on).
    One more normal run on those frames only. Measured 25 Dec on the dev split with its cut-away
    copies (`tu3-follow testset --split dev`: 66 videos, 34 with absent frames), 7 quick starts, minus
    off (AMD EPYC with VNNI): fp32 AO +0.017 [+0.005, +0.032], TPR +0.021 [+0.009, +0.036], TNR
    +0.000, wrong -0.004 [-0.020, +0.011]; int8 AO +0.018 [+0.006, +0.031], TPR +0.021. Where it
    loses: votlt_yamaha, the one dev video with real absences, AO -0.133: the bike is re-found 40
    frames sooner, then leaves by the frame's edge and comes back outside the motion disc."""
    home_look_needs_colour: bool = True
    """The home look only while the colour model is informative (`ColourModel.informative`: the
    target's box scores clearly above its surround), so a detection at home has a second opinion
    besides the look. Measured 25 Dec (same protocol, minus the home look without this condition):
    AO -0.001 [-0.002, -0.000], TPR -0.007, TNR +0.000, wrong -0.005 [-0.016, +0.000]; truck4_1
    (a 6x4-px truck among look-alikes, its colours no different from the road's) goes back from
    715 to 624 frames `present` on another truck over its 7 runs, its cut-away copy from 749 to 400,
    as without the home look, while otb_CarScale's copy keeps its gain. A floor on the target's side
    (10 px) measured the same (AO -0.000, wrong -0.005) and was not kept: one more number to tune."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> Bobby2ParamsError:
            return Bobby2ParamsError(f"Bobby2Params.{name}={getattr(self, name)!r}: {why}")

        if self.threads < 1:
            raise bad("threads", "must be >= 1")
        if self.xi < 0:
            raise bad("xi", "must be >= 0 (0 = never refresh)")
        if self.beta_max is not None and self.beta_max < 1:
            raise bad("beta_max", "must be >= 1 or None")
        if self.eta is not None and self.eta != 0 and self.eta < 2:
            raise bad("eta", "must be >= 2, or 0/None for off (eta=1 would drop every frame)")
        if self.drop_budget_ms is not None and not (self.drop_budget_ms >= 0 and math.isfinite(self.drop_budget_ms)):
            raise bad("drop_budget_ms", "must be a finite number >= 0 or None")
        if self.anchor_slots < 1:
            raise bad("anchor_slots", "must be >= 1 (slot 0 always holds the init exemplar)")
        if self.beta_max is not None and self.anchor_slots > self.beta_max:
            raise bad("anchor_slots", f"must be <= beta_max ({self.beta_max})")
        if self.max_consecutive_drops < 1:
            raise bad("max_consecutive_drops", "must be >= 1")
        for name in (
            "refresh_obj_threshold",
            "refresh_peak_threshold",
            "presence_threshold",
            "relock_threshold",
            "window_influence",
            "size_lr",
            "relock_appearance",
            "relock_quantile",
            "colour_bar_fraction",
            "patch_bar",
            "id_recent",
        ):
            v = getattr(self, name)
            if v is not None and not (0.0 <= v <= 1.0):
                raise bad(name, "must be in [0, 1]")
        if self.context_amount is not None and not (0.0 <= self.context_amount <= 5.0):
            raise bad("context_amount", "must be in [0, 5] or None")
        if self.penalty_k < 0:
            raise bad("penalty_k", "must be >= 0")
        if self.min_size <= 0:
            raise bad("min_size", "must be > 0")
        if self.redetect_growth < 1.0:
            raise bad("redetect_growth", "must be >= 1")
        if self.redetect_patience < 0:
            raise bad("redetect_patience", "must be >= 0")
        if self.redetect_min_target_px < 0:
            raise bad("redetect_min_target_px", "must be >= 0")
        if self.redetect_max_steps < 0:
            raise bad("redetect_max_steps", "must be >= 0")
        if self.relock_confirm < 1:
            raise bad("relock_confirm", "must be >= 1 (1 = the first detection re-locks)")
        if not (self.relock_agree > 0 and math.isfinite(self.relock_agree)):
            raise bad("relock_agree", "must be a finite number > 0 (target sizes)")
        if self.relock_motion_base is not None and not (
            self.relock_motion_base > 0 and math.isfinite(self.relock_motion_base)
        ):
            raise bad("relock_motion_base", "must be a finite number > 0 (target sizes) or None")
        if not (self.relock_motion_speed >= 0 and math.isfinite(self.relock_motion_speed)):
            raise bad("relock_motion_speed", "must be a finite number >= 0 (target sizes per second)")
        if not (self.frame_rate > 0 and math.isfinite(self.frame_rate)):
            raise bad("frame_rate", "must be a finite number > 0 (frames per second)")
        if not (0.0 <= self.id_check <= 1.0):
            raise bad("id_check", "must be in [0, 1] (a fraction of the history's 10 % quantile; 0 = off)")
        if self.id_every < 1:
            raise bad("id_every", "must be >= 1 (1 = every frame)")
        if self.id_follow < 0:
            raise bad("id_follow", "must be >= 0 (0 = only refresh views set the bar)")
        if self.patch_drift_frames < 1:
            raise bad("patch_drift_frames", "must be >= 1")
        if self.relock_history < 1:
            raise bad("relock_history", "must be >= 1")

    @property
    def relock_growth_per_frame(self) -> float:
        """Target sizes the plausible disc grows per lost frame."""
        return self.relock_motion_speed / self.frame_rate

    @property
    def drop_interval(self) -> int:
        """η as an int, 0 when fixed-interval dropping is off."""
        return int(self.eta or 0)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


#: Run-time settings that differ per tracker name (the rest are Bobby2Params' defaults), chosen on the
#: validation videos. bobby2-paper (the 8,632-step head, MODEL_CARD.md `bobby2_paper`): its objectness is
#: confident on far fewer present frames than bobby2's, and a refreshed view taken around its FC box
#: (less precise than the map head's) pulled the box off; on the 7 validation videos AO 0.238 with the
#: defaults, 0.311 at presence 0.2, 0.329 with no refresh (xi 0), 0.355 with both (thresholds 0, 0.3,
#: 0.7, no widening re-detection, no appearance gate, one anchor slot all measured lower).
VARIANT_DEFAULTS: dict[str, dict[str, Any]] = {"bobby2-paper": {"xi": 0, "presence_threshold": 0.2}}


def variant_defaults(variant: str) -> dict[str, Any]:
    """The run-time settings `variant` runs with unless told otherwise (a copy: {} for most names)."""
    return dict(VARIANT_DEFAULTS.get(variant, {}))


def variant_params(variant: str, **fields: Any) -> Bobby2Params:
    """The parameters `variant` runs with: its own settings (VARIANT_DEFAULTS), then `fields` over them."""
    return Bobby2Params(**{**variant_defaults(variant), **fields})


def parse_overrides(items: Iterable[str], reserved: tuple[str, ...] = ("model", "threads")) -> dict[str, Any]:
    """``key=value`` strings (the CLIs' ``--set``) -> Bobby2Params overrides, typed from the fields.

    `reserved` fields have flags of their own and are refused here. The values are not range-checked
    (Bobby2Params does that when it is built); errors name the item and say what would be valid.
    """
    known = {f.name: f for f in fields(Bobby2Params) if f.name not in reserved}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise Bobby2ParamsError(f"--set {item!r}: expected key=value with key one of {', '.join(known)}")
        out[key] = typed_value(item, text, str(known[key].type), Bobby2ParamsError)
    return out
