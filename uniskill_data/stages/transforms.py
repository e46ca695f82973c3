"""Frame transforms and codecs: resize to the stored size, encode to bytes, decode back.

All functions are pure; cv2 does the work (libjpeg-turbo, SIMD resize), RGB in and out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from uniskill_data.errors import ShardError, UniskillError

Aspect = Literal["squash", "center_crop", "pad"]


@dataclass(frozen=True)
class FrameTransform:
    """Resize an RGB frame to ``size`` x ``size``.

    squash: resize both sides (aspect ratio changes; what the official UniSkill code does).
    center_crop: scale the short side to ``size``, crop the centre of the long side.
    pad: scale the long side to ``size``, letterbox the rest with black.

    Either way the whole frame is first scaled to ``scaled_shape(h, w)``, then cropped or padded.
    A video decoder given ``scaled_shape`` as its plan does that scaling itself (libswscale);
    a frame that arrives already at that size is only cropped or padded here.
    """

    size: int = 256
    aspect: Aspect = "squash"

    def scaled_shape(self, h: int, w: int) -> tuple[int, int]:
        """(h, w) the whole (h, w) frame is scaled to before the crop or pad. Idempotent: a
        frame of the returned shape maps to itself, so a pre-scaled frame is not resized again."""
        s = self.size
        if self.aspect == "squash":
            return s, s
        if self.aspect == "center_crop":
            scale = s / min(h, w)
            return max(s, round(h * scale)), max(s, round(w * scale))
        scale = s / max(h, w)
        return max(1, min(s, round(h * scale))), max(1, min(s, round(w * scale)))

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        if frame.ndim == 2:
            frame = np.repeat(frame[:, :, None], 3, axis=2)
        h, w = frame.shape[:2]
        s = self.size
        nh, nw = self.scaled_shape(h, w)
        out = _resize(frame, nw, nh)
        if self.aspect == "squash":
            return out
        if self.aspect == "center_crop":
            y, x = (nh - s) // 2, (nw - s) // 2
            return np.ascontiguousarray(out[y : y + s, x : x + s])
        padded = np.zeros((s, s, 3), dtype=np.uint8)
        y, x = (s - nh) // 2, (s - nw) // 2
        padded[y : y + nh, x : x + nw] = out
        return padded


def _resize(frame: np.ndarray, w: int, h: int) -> np.ndarray:
    if frame.shape[1] == w and frame.shape[0] == h:
        return np.ascontiguousarray(frame)
    shrinking = w * h < frame.shape[0] * frame.shape[1]
    # INTER_AREA for downscaling avoids aliasing; bilinear when enlarging small sources.
    return cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


def encode_frame(rgb: np.ndarray, fmt: str = "jpg", quality: int = 90) -> bytes:
    """RGB uint8 -> JPEG or PNG bytes (deterministic for the same pixels and settings)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if fmt == "jpg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        raise UniskillError(f"unknown frame format {fmt!r}; use frames.format: jpg or png")
    if not ok:
        raise UniskillError(f"cv2 failed to encode a {rgb.shape} frame as {fmt}")
    return buf.tobytes()


def decode_frame(data: bytes) -> np.ndarray:
    """JPEG/PNG bytes -> RGB uint8 (H, W, 3). Callers add the shard and sample to the error."""
    arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR_RGB)
    if arr is None:
        raise ShardError("not a decodable JPEG/PNG image")
    return arr
