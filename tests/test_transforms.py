from __future__ import annotations

import numpy as np
import pytest

from uniskill_data.errors import ShardError
from uniskill_data.stages.transforms import FrameTransform, decode_frame, encode_frame


def frame(h, w):
    f = np.zeros((h, w, 3), np.uint8)
    f[:, : w // 2] = (255, 0, 0)  # left half red, right half blue
    f[:, w // 2 :] = (0, 0, 255)
    return f


def test_squash_keeps_everything_in_view():
    out = FrameTransform(64, "squash")(frame(90, 160))
    assert out.shape == (64, 64, 3)
    assert tuple(out[32, 5]) == (255, 0, 0) and tuple(out[32, 60]) == (0, 0, 255)


def test_center_crop_cuts_the_long_side():
    f = frame(100, 300)
    f[:, :100] = (0, 255, 0)  # the left third is cropped away
    out = FrameTransform(50, "center_crop")(f)
    assert out.shape == (50, 50, 3)
    assert not np.any(np.all(out == (0, 255, 0), axis=-1))


def test_pad_letterboxes():
    out = FrameTransform(64, "pad")(frame(32, 64))
    assert out.shape == (64, 64, 3)
    assert out[:15].max() == 0 and out[-15:].max() == 0 and out[32].max() == 255


def test_png_is_lossless_and_jpeg_close():
    rng = np.random.default_rng(0)
    f = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)
    assert np.array_equal(decode_frame(encode_frame(f, "png")), f)
    smooth = np.full((32, 32, 3), (10, 120, 240), np.uint8)
    assert np.abs(decode_frame(encode_frame(smooth, "jpg", 95)).astype(int) - smooth).max() <= 3


def test_undecodable_bytes():
    with pytest.raises(ShardError, match="not a decodable"):
        decode_frame(b"garbage")
