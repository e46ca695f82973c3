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


def float_reference(frame, h: int, w: int, left_half: bool = False) -> np.ndarray:
    """``left_half``: of the left view of side-by-side stereo alone (each plane cut first)."""
    def box(plane):
        return np.asarray(Image.fromarray(plane.astype(np.float32), mode="F").resize((w, h), Image.BOX), np.float64)

    planes = [np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, : p.width] for p in frame.planes]
    if left_half:
        planes = [p[:, : p.shape[1] // 2] for p in planes]
    y, u, v = ((box(p) - c) * 255 / r for p, c, r in zip(planes, (16, 128, 128), (219, 224, 224)))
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
    """The frames equal the FFmpeg CLI's scale filters with the steps and flags we document, bit
    for bit: each plane area-scaled to the output size in 4:4:4, then converted to RGB."""
    h, w = FrameTransform(64, aspect).scaled_shape(H, W)
    raw = subprocess.run(
        ["ffmpeg", "-v", "error", "-i", str(clip), "-vf",
         f"scale={w}:{h}:flags=area,format=yuv444p,scale=flags=area,format=rgb24",
         "-f", "rawvideo", "-pix_fmt", "rgb24", "-"], check=True, capture_output=True, timeout=60,
    ).stdout
    ep = video_episode(clip, id="c", source="s", embodiment="human")
    ours = np.stack(list(ep.iter_frames(resize_to=FrameTransform(64, aspect).scaled_shape)))
    np.testing.assert_array_equal(ours, np.frombuffer(raw, np.uint8).reshape(N, h, w, 3))


def _stereo_clip(path: Path, w: int, h: int, n: int = 3) -> Path:
    """Side-by-side stereo: a textured left view beside a flat bright-yellow right view, so any
    right-view pixel averaged into the left view shows in its last columns."""
    rng = np.random.default_rng(1)
    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=Fraction(12))
        st.width, st.height, st.pix_fmt = 2 * w, h, "yuv420p"
        st.options = {"crf": "18"}
        for _ in range(n):
            left = rng.integers(0, 120, (h, w, 3)).astype(np.uint8)
            right = np.full((h, w, 3), (250, 250, 20), np.uint8)
            for p in st.encode(av.VideoFrame.from_ndarray(np.concatenate([left, right], 1), format="rgb24")):
                out.mux(p)
        for p in st.encode():
            out.mux(p)
    return path


@pytest.mark.parametrize("size, aspect", [(64, "squash"), (64, "center_crop"), (64, "pad"), (256, "squash"), (256, "center_crop"), (256, "pad")])
def test_stereo_left_view_is_scaled_in_the_decoder_without_bleeding_across_the_seam(tmp_path, size, aspect):
    """DROID's side-by-side files: the whole frame is scaled to twice the view's planned width
    and cut. Against a float reference of the left view alone, the result (and its last
    columns, next to the seam) is at least as close as the old cut + cv2 INTER_AREA. 512 -> 256
    across is the 2x shrink at the limit of the decoder path."""
    from uniskill_data.video import decode_frames

    clip = _stereo_clip(tmp_path / "stereo.mp4", 512, 288)
    transform = FrameTransform(size, aspect)
    ours = list(decode_frames(clip, resize_to=transform.scaled_shape, left_half=True))
    with av.open(str(clip)) as c:
        decoded = list(c.decode(c.streams.video[0]))
    h, w = transform.scaled_shape(288, 512)
    assert len(ours) == len(decoded)
    for f, a in zip(decoded, ours):
        if 2 * w > 512:  # under a 2x shrink across: the full-size view, which the transform resizes
            assert a.shape[:2] == (288, 512)
            a = cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA)
        assert a.shape[:2] == (h, w)
        ref = float_reference(f, h, w, left_half=True)
        old = cv2.resize(np.ascontiguousarray(f.to_ndarray(format="rgb24")[:, :512]), (w, h), interpolation=cv2.INTER_AREA)
        # (On pure noise at a shrink under ~1.2x, 288 -> 256 here, libswscale's area filter is
        # ~0.5 dB below cv2's, in one step as in two: a property of the filter, not of the cut.)
        assert psnr(a, ref) >= psnr(old, ref) - 0.6
        # Yellow (250, 250, 20) averaged in would lift R and G and sink B in the last column.
        bias = (a[:, -1].astype(np.float64) - ref[:, -1]).mean(0)
        assert bias[:2].max() < 4 and bias[2] > -4, f"the right view bled in: last column off by {bias} on average"


def test_stereo_left_view_below_a_2x_shrink_is_cut_at_full_size(tmp_path):
    """Under a 2x horizontal shrink the area filter would reach across the seam: the view is cut
    from the full-size frame, exactly as before, and the transform resizes it."""
    from uniskill_data.video import decode_frames

    clip = _stereo_clip(tmp_path / "stereo.mp4", 320, 180)
    plan = FrameTransform(200).scaled_shape  # 320 -> 200 across: 1.6x
    ours = list(decode_frames(clip, resize_to=plan, left_half=True))
    with av.open(str(clip)) as c:
        full = [f.to_ndarray(format="rgb24")[:, :320] for f in c.decode(c.streams.video[0])]
    assert len(ours) == len(full)
    for a, b in zip(ours, full):
        np.testing.assert_array_equal(a, b)
