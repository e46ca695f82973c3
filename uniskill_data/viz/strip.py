"""Images `inspect` makes from stored frames: the episode strip and a rejected pair side by side.

Everything else in the recording is the stored JPEG/PNG bytes as they are; these two are the only
images decoded and re-encoded (JPEG, quality 90), since Rerun has no view that lays several images
of one entity out in a row.

The strip is ``m`` (at most ``STRIP_FRAMES``) thumbnails of evenly spaced frames, with no gap, so
that x runs linearly with the frame index: frame ``i`` of ``n`` sits at
``x = (i + 0.5) / n * width`` (the centre of its share of the strip), which is where the anchor
marks and the pair's span are drawn."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STRIP_FRAMES = 8
STRIP_HEIGHT = 96  # px; smaller stored frames keep their own height
GAP = 4  # px between the two frames of a rejected pair


def _decode(blob: bytes) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("a stored frame does not decode")
    return img


def _encode(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def _fit(img: np.ndarray, height: int) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if h == height:
        return img
    return cv2.resize(img, (max(1, round(w * height / h)), height), interpolation=cv2.INTER_AREA)


def strip_indices(n: int, m: int = STRIP_FRAMES) -> list[int]:
    """The frames the strip shows: the middle frame of each of ``m`` equal shares of ``n``."""
    m = min(m, n)
    return [int((s + 0.5) * n / m) for s in range(m)]


@dataclass(frozen=True)
class Strip:
    jpeg: bytes
    width: int
    height: int
    frames: int  # n, the episode's frame count

    def x(self, i: float) -> float:
        """Where frame ``i`` sits along the strip."""
        return (i + 0.5) / self.frames * self.width


def episode_strip(frames: list[bytes]) -> Strip:
    """The strip of an episode's stored frames (at least one)."""
    imgs = [_decode(frames[i]) for i in strip_indices(len(frames))]
    height = min(STRIP_HEIGHT, imgs[0].shape[0])
    # Equal widths, so that each share of the strip is as wide as the next.
    width = max(1, round(imgs[0].shape[1] * height / imgs[0].shape[0]))
    import cv2

    row = np.hstack([cv2.resize(im, (width, height), interpolation=cv2.INTER_AREA) for im in imgs])
    return Strip(_encode(row), row.shape[1], row.shape[0], len(frames))


def side_by_side(left: bytes, right: bytes | None) -> bytes:
    """A rejected pair as one image: frame t, a gap, frame t+k (one frame for a frame-level reject)."""
    a = _decode(left)
    if right is None:
        return _encode(a)
    b = _fit(_decode(right), a.shape[0])
    gap = np.full((a.shape[0], GAP, 3), 255, np.uint8)
    return _encode(np.hstack([a, gap, b]))
