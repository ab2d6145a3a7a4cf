"""Square context crops, shared by the runtime and the training code so both see identical pixels.

SiamFC/SiamRPN convention: around a target of size (w, h) the exemplar crop side is
s_z = sqrt((w + c(w+h)) * (h + c(w+h))) with context factor c, and the search crop side is
s_x = s_z * search_size / exemplar_size. Crops are always square and centred on the requested point;
where they leave the image the missing pixels are padded with a constant colour (not clipped), so a
target at the border stays where the network expects it. One `cv2.warpAffine` per crop, written into a
caller-owned buffer when given.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from tracker.base import Box


def context_side(w: float, h: float, context: float = 0.5) -> float:
    """Exemplar-crop side (pixels) for a w x h target with context factor `context`."""
    pad = context * (w + h)
    return math.sqrt(max(w + pad, 1.0) * max(h + pad, 1.0))


def crop_square(
    frame: np.ndarray,
    center: tuple[float, float],
    side: float,
    out_size: int,
    pad_color: tuple[float, float, float] | None = None,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Crop a `side` x `side` square centred on `center` (x, y) and resize it to `out_size`.

    Returns the crop (H=W=out_size, same dtype as `frame`) and the scale crop_pixels / frame_pixels.
    `pad_color` defaults to the frame's mean colour (SiamFC); `out`, when given, is reused.
    """
    if side <= 0 or not math.isfinite(side):
        raise ValueError(f"crop side must be positive and finite, got {side}")
    scale = out_size / side
    cx, cy = center
    # Continuous coordinates (pixel i spans [i, i+1)): U = scale * (X - cx) + out_size / 2.
    # warpAffine works on pixel-centre indices (X - 0.5), hence the half-pixel terms.
    tx = scale * (0.5 - cx) + out_size / 2.0 - 0.5
    ty = scale * (0.5 - cy) + out_size / 2.0 - 0.5
    m = np.array([[scale, 0.0, tx], [0.0, scale, ty]], dtype=np.float64)
    if pad_color is None:
        mean = frame.reshape(-1, frame.shape[2]).mean(axis=0) if frame.ndim == 3 else [frame.mean()]
        border = [float(v) for v in mean]
    else:
        border = [float(v) for v in pad_color]
    dst = out if out is not None else np.empty((out_size, out_size) + frame.shape[2:], frame.dtype)
    cv2.warpAffine(
        frame,
        m,
        (out_size, out_size),
        dst=dst,
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border,
    )
    return dst, scale


def box_to_crop(box: Box, center: tuple[float, float], scale: float, out_size: int) -> Box:
    """A frame-pixel box (x, y, w, h) expressed in the pixels of the crop made by `crop_square`."""
    x, y, w, h = box
    ox = out_size / 2.0 - scale * center[0]
    oy = out_size / 2.0 - scale * center[1]
    return (x * scale + ox, y * scale + oy, w * scale, h * scale)


def box_from_crop(box: Box, center: tuple[float, float], scale: float, out_size: int) -> Box:
    """Inverse of `box_to_crop`: a crop-pixel box back in frame pixels."""
    x, y, w, h = box
    ox = out_size / 2.0 - scale * center[0]
    oy = out_size / 2.0 - scale * center[1]
    return ((x - ox) / scale, (y - oy) / scale, w / scale, h / scale)
