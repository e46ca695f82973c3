"""Video frames are scaled in the decoder (libswscale), and center_crop / pad then work on the
already-small frame. Quality is checked against a float reference resize, not against itself:
the area average, in float64, of the decoded Y, U and V planes, converted to RGB with the
BT.601 limited-range matrix (swscale's default for untagged yuv420p)."""

from __future__ import annotations

import shutil
import subprocess
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from PIL import Image

from uniskill_data.stages.transforms import FrameTransform
from uniskill_data.video import video_episode

W, H, N = 320, 180, 6


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scale") / "textured.mp4"
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([xx * 255 // W, yy * 255 // H, (xx + yy) * 255 // (W + H)], -1)
    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=Fraction(12))
        st.width, st.height, st.pix_fmt = W, H, "yuv420p"
        st.options = {"crf": "18"}
        for i in range(N):
            img = (base + rng.integers(0, 60, (H, W, 3))).clip(0, 255).astype(np.uint8)
            img[60:100, 20 + 30 * i : 60 + 30 * i] = (230, 30, 30)  # a moving object with hard edges
            for p in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(p)
        for p in st.encode():
            out.mux(p)
    return path


def float_reference(frame, h: int, w: int) -> np.ndarray:
    def box(plane):
        return np.asarray(Image.fromarray(plane.astype(np.float32), mode="F").resize((w, h), Image.BOX), np.float64)

    y, u, v = (np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, : p.width] for p in frame.planes)
    y, u, v = (box(y) - 16) * 255 / 219, (box(u) - 128) * 255 / 224, (box(v) - 128) * 255 / 224
    return np.stack([y + 1.402 * v, y - 0.344136 * u - 0.714136 * v, y + 1.772 * u], -1).clip(0, 255)


def psnr(a: np.ndarray, ref: np.ndarray) -> float:
    return float(10 * np.log10(255**2 / np.mean((a.astype(np.float64) - ref) ** 2)))


@pytest.mark.parametrize("aspect, shape", [("squash", (64, 64)), ("center_crop", (64, 114)), ("pad", (36, 64))])
def test_decoder_yields_the_transforms_plan_and_the_transform_only_crops(clip, aspect, shape):
    transform = FrameTransform(64, aspect)
    assert transform.scaled_shape(H, W) == shape
    ep = video_episode(clip, id="c", source="s", embodiment="human")
    scaled = list(ep.iter_frames(resize_to=transform.scaled_shape))
    assert {f.shape for f in scaled} == {(*shape, 3)} and len(scaled) == N
    for f in scaled:  # already at the planned size: crop/pad only, no second resample
        out = transform(f)
        assert out.shape == (64, 64, 3)
        if aspect == "center_crop":
            np.testing.assert_array_equal(out, f[:, 25:89])
        elif aspect == "pad":
            np.testing.assert_array_equal(out[14:50], f)
            assert not out[:14].any() and not out[50:].any()


def test_decoder_scaling_is_closer_to_a_float_reference_than_cv2_area(clip):
    ep = video_episode(clip, id="c", source="s", embodiment="human")
    ours = list(ep.iter_frames(resize_to=FrameTransform(64).scaled_shape))
    with av.open(str(clip)) as c:
        decoded = list(c.decode(c.streams.video[0]))
    refs = [float_reference(f, 64, 64) for f in decoded]
    old = [cv2.resize(f.to_ndarray(format="rgb24"), (64, 64), interpolation=cv2.INTER_AREA) for f in decoded]
    ours_db = np.mean([psnr(a, r) for a, r in zip(ours, refs)])
    old_db = np.mean([psnr(a, r) for a, r in zip(old, refs)])
    assert ours_db >= old_db, (ours_db, old_db)
    assert ours_db > 40, ours_db


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs the ffmpeg CLI as the reference scaler")
@pytest.mark.parametrize("aspect", ["squash", "center_crop"])
def test_decoder_scaling_is_ffmpegs_own_scale_filter(clip, aspect):
    """The frames equal the FFmpeg CLI's scale filter with the flags we document, bit for bit."""
    h, w = FrameTransform(64, aspect).scaled_shape(H, W)
    raw = subprocess.run(
        ["ffmpeg", "-v", "error", "-i", str(clip), "-vf", f"scale={w}:{h}:flags=area+accurate_rnd+full_chroma_int",
         "-f", "rawvideo", "-pix_fmt", "rgb24", "-"], check=True, capture_output=True, timeout=60,
    ).stdout
    ep = video_episode(clip, id="c", source="s", embodiment="human")
    ours = np.stack(list(ep.iter_frames(resize_to=FrameTransform(64, aspect).scaled_shape)))
    np.testing.assert_array_equal(ours, np.frombuffer(raw, np.uint8).reshape(N, h, w, 3))
