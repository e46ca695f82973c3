"""``filters.write_rejects``: small JPEG thumbnails of a few rejected frames and pairs, made in
the worker from the stored frames (which it has to hand), for the build's ``rejects/`` folder.
They travel beside the sample (``EpisodeSample.aside``), never into a training shard."""

from __future__ import annotations

import cv2
import numpy as np

REJECT_THUMB = 96  # px per frame; a pair is two side by side with a 2 px gap


def _small(blob: bytes, frame_size: int) -> np.ndarray:
    factor = next((f for f in (8, 4, 2) if frame_size // f >= REJECT_THUMB), 1)
    flag = {8: cv2.IMREAD_REDUCED_COLOR_8, 4: cv2.IMREAD_REDUCED_COLOR_4, 2: cv2.IMREAD_REDUCED_COLOR_2, 1: cv2.IMREAD_COLOR}[factor]
    img = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), flag)
    if img.shape[:2] != (REJECT_THUMB, REJECT_THUMB):
        img = cv2.resize(img, (REJECT_THUMB, REJECT_THUMB), interpolation=cv2.INTER_AREA)
    return img


def reject_thumbnails(frames, rejects: dict[str, list], frame_size: int) -> list[dict]:
    """[{reason, frames: [i] or [t, j], jpg: bytes}] in reason order, then example order."""
    out = []
    for reason in sorted(rejects):
        for ex in rejects[reason]:
            idx = [int(ex)] if np.isscalar(ex) else [int(x) for x in ex]
            imgs = [_small(frames[i], frame_size) for i in idx]
            if len(imgs) == 2:
                gap = np.full((REJECT_THUMB, 2, 3), 255, np.uint8)
                imgs = [imgs[0], gap, imgs[1]]
            ok, buf = cv2.imencode(".jpg", np.hstack(imgs), [cv2.IMWRITE_JPEG_QUALITY, 85])
            out.append({"reason": reason, "frames": idx, "jpg": buf.tobytes()})
    return out


def duplicate_thumbnail(sample) -> list[dict]:
    """A duplicate episode's first frame (decided in the build's main process)."""
    size = int(sample.meta["frame_size"][0])
    return reject_thumbnails(sample.frames, {"duplicates": [0]}, size)
