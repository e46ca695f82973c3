"""Frames stored as one image file each (H2O's PNGs, BridgeData's JPEGs): read in order."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from uniskill_data.errors import SourceError


def read_image_files(files: list[Path], episode: str) -> Iterator[np.ndarray]:
    """RGB uint8 frames of ``files`` in order; every frame must decode and share one size."""
    import cv2

    shape = None
    for path in files:
        rgb = cv2.imread(str(path), cv2.IMREAD_COLOR_RGB)
        if rgb is None:
            raise SourceError(f"not a decodable image (truncated or not {path.suffix[1:].upper()}?)",
                              path=str(path), episode=episode)
        if shape is None:
            shape = rgb.shape
        elif rgb.shape != shape:
            raise SourceError(f"frame is {rgb.shape[1]}x{rgb.shape[0]}, earlier frames {shape[1]}x{shape[0]}",
                              path=str(path), episode=episode)
        yield rgb
