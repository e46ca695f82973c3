"""``depth: {from: source}``: a source's own metric depth stored as the model's depth is (relative
inverse depth, min-max per frame, PNG16), checked against closed-form references: planes whose
inverse depth is linear in the pixel coordinates, so an area resize keeps it exact and the stored
value at each stored pixel is known without running the code under test."""

from __future__ import annotations

import numpy as np
import pytest

from uniskill_data.config import DepthConfig, load_pipeline
from uniskill_data.episode import Episode
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.stages.depth import PNG16_MAX_ERROR, decode_depth
from uniskill_data.stages.depth_source import source_depth_members
from uniskill_data.stages.transforms import FrameTransform

H, W, N = 48, 64, 5


def _inverse_plane(t: int, h: int = H, w: int = W) -> np.ndarray:
    """1/z at pixel centres: a plane whose tilt turns with t (so frames differ after min-max)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    return 0.5 + 0.02 * x + 0.01 * (t + 1) * y


def _episode(depth_maps, n=N) -> Episode:
    return Episode(
        id="ep", source="s", embodiment="e", camera="c", fps=10.0, timestamps=np.arange(n) / 10.0,
        frames=lambda: iter([np.zeros((H, W, 3), np.uint8)] * n), path="/data/ep",
        depth=lambda: iter(depth_maps),
    )


def _expected(t: int, size: int, aspect: str) -> np.ndarray:
    """1/z at each stored pixel, from geometry alone: where each stored pixel's centre lands in the source."""
    s = size
    if aspect == "squash":
        sy, sx, oy, ox = H / s, W / s, 0.0, 0.0
    else:  # center_crop: scale the short side (H) to s, crop the long side's centre
        scale = s / H
        nw = round(W * scale)
        sy, sx = H / s, W / nw  # the resize's own ratios (nw is rounded)
        oy, ox = 0.0, (nw - s) // 2
    y, x = np.mgrid[0:s, 0:s].astype(np.float64) + 0.5
    inv = 0.5 + 0.02 * (x + ox) * sx + 0.01 * (t + 1) * (y + oy) * sy
    return inv


@pytest.mark.parametrize("aspect", ["squash", "center_crop"])
def test_stored_depth_is_min_max_inverse_depth_in_the_frames_geometry(aspect):
    metres = [(1.0 / _inverse_plane(t)).astype(np.float32) for t in range(N)]
    blobs, meta = source_depth_members(_episode(metres), FrameTransform(16, aspect))
    assert len(blobs) == N and meta["provider"] == "source" and meta["frames"] == N
    for t, blob in enumerate(blobs):
        got = decode_depth(blob)
        assert got.shape == (16, 16)
        # float32 input and INTER_AREA's own rounding besides the PNG16 step
        inv = _expected(t, 16, aspect)
        np.testing.assert_allclose(got, (inv - inv.min()) / (inv.max() - inv.min()), atol=PNG16_MAX_ERROR + 2e-4, err_msg=f"frame {t}")
    # nearer is larger: the left column (largest z) is 0, and the range is of 1/z
    assert decode_depth(blobs[0])[:, 0].max() < decode_depth(blobs[0])[:, -1].min()
    assert meta["raw_min"] == pytest.approx(min(_expected(t, 16, aspect).min() for t in range(N)), rel=1e-3)
    assert meta["raw_max"] == pytest.approx(max(_expected(t, 16, aspect).max() for t in range(N)), rel=1e-3)


def test_flat_and_missing_values():
    flat = np.full((H, W), 2.0, np.float32)
    holes = (1.0 / _inverse_plane(0)).astype(np.float32)
    holes[:4, :4] = 0.0
    holes[-1, -1] = np.nan
    blobs, meta = source_depth_members(_episode([flat, holes], n=2), FrameTransform(W, "squash"))
    assert not decode_depth(blobs[0]).any() and meta["flat_frames"] == 1
    got = decode_depth(blobs[1])
    assert got[:4, :4].max() == 0.0 and got[-1, -1] == 0.0  # no value = as far as it gets
    assert got[10, 10] > 0.0


def test_count_mismatch_and_no_depth_are_source_errors():
    one = [np.ones((H, W), np.float32)]
    with pytest.raises(SourceError, match="1 maps for 5 frames") as err:
        source_depth_members(_episode(one), FrameTransform(16))
    assert err.value.episode == "ep"
    with pytest.raises(SourceError, match="more maps"):
        source_depth_members(_episode(one * 6), FrameTransform(16))
    bare = _episode(one)
    bare.depth = None
    with pytest.raises(SourceError, match="no recorded depth"):
        source_depth_members(bare, FrameTransform(16))


def test_config_from_source_needs_no_model_and_model_needs_one():
    assert DepthConfig.model_validate({"from": "source"}).model is None
    assert DepthConfig.model_validate({"from": "source"}).model_dump(mode="json")["from"] == "source"
    with pytest.raises(ValueError, match="depth.model is required"):
        DepthConfig.model_validate({})
    with pytest.raises(ValueError):
        DepthConfig.model_validate({"from": "camera"})


def test_preflight_names_a_source_without_depth(tmp_path):
    from uniskill_data.preflight import check_pipeline

    (tmp_path / "videos").mkdir()
    cfg = load_pipeline(data={
        "sources": [{"kind": "video_folder", "name": "clips", "path": str(tmp_path / "videos"), "embodiment": "human"}],
        "depth": {"from": "source"},
    })
    with pytest.raises(ConfigError, match=r"sources\[0\] \(clips\): depth.from is source, but the video_folder source"):
        check_pipeline(cfg)
