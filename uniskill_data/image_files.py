"""Frames stored as one image file each (H2O's PNGs, BridgeData's JPEGs): read in order.

Every file's size is read from its PNG or JPEG header before it is decoded, so a file claiming
30000x30000 (a decompression bomb: 2.7 GB of RGB from a few KB) is refused, not decoded, and a
frame of another size than the first is refused before decoding too.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from uniskill_data.config import DEFAULT_MAX_PIXELS
from uniskill_data.errors import SourceError

_PNG = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic ...); C4, C8 and CC
# share the range but are tables, not frames.
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def image_size(path: str | Path | bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's start-of-frame segment, reading only the
    header; None if the file is neither or its header is cut or malformed. ``bytes`` are an
    image held in memory (a ROS CompressedImage payload)."""
    with io.BytesIO(path) if isinstance(path, bytes | memoryview) else open(path, "rb") as f:
        head = f.read(24)
        if head.startswith(_PNG):
            if len(head) < 24 or head[12:16] != b"IHDR":
                return None
            return struct.unpack(">II", head[16:24])
        if not head.startswith(b"\xff\xd8"):
            return None
        f.seek(2)
        while True:
            if f.read(1) != b"\xff":
                return None  # not a marker where one must be (or end of file)
            marker = b"\xff"
            while marker == b"\xff":  # fill bytes before a marker code
                marker = f.read(1)
            if not marker:
                return None
            code = marker[0]
            if code in (0x01, *range(0xD0, 0xD8)):  # markers without a length
                continue
            if code in (0xD9, 0xDA):  # end of image / start of scan before any frame header
                return None
            raw = f.read(2)
            if len(raw) < 2:
                return None
            length = struct.unpack(">H", raw)[0]
            if length < 2:
                return None
            if code in _SOF:
                seg = f.read(5)
                if len(seg) < 5:
                    return None
                height, width = struct.unpack(">HH", seg[1:5])
                return (width, height) if width and height else None
            f.seek(length - 2, 1)


def over_pixels(width: int, height: int, max_pixels: int) -> str | None:
    """The reason a frame of this declared size is refused, or None if it is within the limit."""
    if width * height <= max_pixels:
        return None
    return (f"frame claims {width}x{height} = {width * height / 1e6:.1f} MP, over frames.max_pixels "
            f"({max_pixels / 1e6:.1f} MP); not decoded (a decompression bomb, or raise the limit)")


def check_pixels(width: int, height: int, max_pixels: int, *, path: str, episode: str | None) -> None:
    reason = over_pixels(width, height, max_pixels)
    if reason:
        raise SourceError(reason, path=path, episode=episode)


class ImageFiles:
    """``Episode.frames`` for one image file per frame: a callable returning the RGB uint8 frames
    in order. Each file's header is checked before it is decoded: PNG or JPEG, at most
    ``max_pixels`` (the build sets it from ``frames.max_pixels``), the first file's size."""

    def __init__(self, files: list[Path], episode: str, max_pixels: int = DEFAULT_MAX_PIXELS):
        self.files, self.episode, self.max_pixels = list(files), episode, max_pixels

    def size(self, index: int = 0) -> tuple[int, int]:
        """(width, height) of one file from its header, after the checks; nothing is decoded."""
        path = self.files[index]
        try:
            size = image_size(path)
        except OSError as exc:
            raise SourceError(f"cannot read image: {exc}", path=str(path), episode=self.episode) from None
        if size is None:
            raise SourceError(f"not a decodable image (no PNG or JPEG header: truncated or not {path.suffix[1:].upper()}?)",
                              path=str(path), episode=self.episode)
        check_pixels(*size, self.max_pixels, path=str(path), episode=self.episode)
        return size

    def __call__(self) -> Iterator[np.ndarray]:
        import cv2

        first = None
        for i, path in enumerate(self.files):
            size = self.size(i)
            if first is None:
                first = size
            elif size != first:
                raise SourceError(f"frame is {size[0]}x{size[1]}, earlier frames {first[0]}x{first[1]}",
                                  path=str(path), episode=self.episode)
            rgb = cv2.imread(str(path), cv2.IMREAD_COLOR_RGB)
            if rgb is None:
                raise SourceError(f"not a decodable image (truncated or not {path.suffix[1:].upper()}?)",
                                  path=str(path), episode=self.episode)
            if (rgb.shape[1], rgb.shape[0]) != size:  # the header lied about the size
                raise SourceError(f"decodes to {rgb.shape[1]}x{rgb.shape[0]}, its header says {size[0]}x{size[1]}",
                                  path=str(path), episode=self.episode)
            yield rgb


def read_image_files(files: list[Path], episode: str, max_pixels: int = DEFAULT_MAX_PIXELS) -> Iterator[np.ndarray]:
    """RGB uint8 frames of ``files`` in order; every frame must decode and share one size."""
    return ImageFiles(files, episode, max_pixels)()
