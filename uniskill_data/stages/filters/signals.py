"""Small per-frame thumbnails every filter works on, made from the *stored* frames.

Decoding the stored JPEG at 1/2, 1/4 or 1/8 scale (libjpeg's DCT scaling) costs a fraction of a
full decode, so the filters add little to a build, and build and loader see the same pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

THUMB = 32  # colour thumbnails for exposure, frozen, cuts and hashes (build time only)
MOTION = 16  # grey thumbnails stored with the episode for the static test (build and loader)

_REDUCED = {8: cv2.IMREAD_REDUCED_COLOR_8, 4: cv2.IMREAD_REDUCED_COLOR_4, 2: cv2.IMREAD_REDUCED_COLOR_2, 1: cv2.IMREAD_COLOR}


def thumbnail(blob: bytes, size: int) -> np.ndarray:
    """A stored frame (JPEG/PNG bytes of a size x size frame) as a THUMB x THUMB BGR uint8 image."""
    factor = next(f for f in (8, 4, 2, 1) if size // f >= THUMB)
    img = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), _REDUCED[factor])
    if img is None:
        raise ValueError("stored frame does not decode")
    if img.shape[:2] != (THUMB, THUMB):
        shrink = img.shape[0] > THUMB
        img = cv2.resize(img, (THUMB, THUMB), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return img


def thumbnails(blobs: list[bytes], size: int) -> np.ndarray:
    """(n, THUMB, THUMB, 3) BGR uint8."""
    return np.stack([thumbnail(b, size) for b in blobs]) if blobs else np.zeros((0, THUMB, THUMB, 3), np.uint8)


def grey(thumbs: np.ndarray) -> np.ndarray:
    """(n, THUMB, THUMB) float32 luma (BT.601, as cv2)."""
    b, g, r = (thumbs[..., c].astype(np.float32) for c in range(3))
    return 0.114 * b + 0.587 * g + 0.299 * r


def motion_thumbs(grey_thumbs: np.ndarray) -> np.ndarray:
    """(n, MOTION, MOTION) uint8: 2x2 means of the grey thumbnails (what ``thumbs.npy`` stores)."""
    n = len(grey_thumbs)
    f = THUMB // MOTION
    small = grey_thumbs.reshape(n, MOTION, f, MOTION, f).mean(axis=(2, 4))
    return np.clip(np.rint(small), 0, 255).astype(np.uint8)
