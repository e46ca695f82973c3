"""The depth stage, on a tiny random-init Depth-Anything checkpoint saved the way the real one is
(config.json + model.safetensors + preprocessor_config.json) and loaded through the same code."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.stages.depth import (
    DEPTH_SUFFIX,
    PNG16_MAX_ERROR,
    DepthConfig,
    DepthModelError,
    DepthStage,
    decode_depth,
    encode_depth,
    load_depth_model,
    model_fingerprint,
)
from uniskill_data.stages.transforms import decode_frame, encode_frame

RES = 28  # model input: 2x2 patches of 14, enough to exercise the whole network in milliseconds
SIZE = 32  # stored frame size

# The image processor settings of depth-anything/Depth-Anything-V2-Small-hf (preprocessor_config.json).
REAL_PROCESSOR = {
    "do_normalize": True,
    "do_pad": False,
    "do_rescale": True,
    "do_resize": True,
    "ensure_multiple_of": 14,
    "image_mean": [0.485, 0.456, 0.406],
    "image_std": [0.229, 0.224, 0.225],
    "keep_aspect_ratio": True,
    "resample": 3,
    "rescale_factor": 0.00392156862745098,
    "size": {"height": 518, "width": 518},
}


def save_tiny_checkpoint(directory: Path, seed: int = 0) -> Path:
    """A random-init DepthAnythingForDepthEstimation with a 2-layer Dinov2 backbone, saved with
    save_pretrained plus the real model's processor config."""
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessor

    backbone = Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                            image_size=RES, patch_size=14, out_indices=[1, 2], reshape_hidden_states=False)
    config = DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=32, neck_hidden_sizes=[8, 16],
                                 reassemble_factors=[2, 1], fusion_hidden_size=8, head_hidden_size=8)
    model = DepthAnythingForDepthEstimation(config).eval()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        # Default init gives a near-zero, mostly ReLU-clipped output; these weights give a
        # positive, spatially varying one, so min-max normalisation is exercised for real.
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)
        model.head.conv3.weight.abs_()
        model.head.conv3.bias.fill_(0.1)
    model.save_pretrained(directory)
    DPTImageProcessor(**REAL_PROCESSOR).save_pretrained(directory)
    return directory


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return save_tiny_checkpoint(tmp_path_factory.mktemp("tiny-depth-anything"))


def synthetic_frame(seed: int, h: int = SIZE, w: int = SIZE) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([x * (3 + seed % 5), y * (2 + seed % 3), (x + y) * 2], axis=-1)
    return np.clip(base + rng.integers(0, 40, (h, w, 3)), 0, 255).astype(np.uint8)


def make_sample(key: str, seeds: list[int], fmt: str = "jpg", source: str = "src") -> EpisodeSample:
    return EpisodeSample(
        key=key,
        meta={"source": source, "episode": key},
        frames=[encode_frame(synthetic_frame(s), fmt) for s in seeds],
        frame_ext=fmt,
    )


def config_for(checkpoint: Path, **kw) -> DepthConfig:
    return DepthConfig(model=checkpoint, resolution=kw.pop("resolution", RES), batch_size=kw.pop("batch_size", 4),
                       device="cpu", **kw)


def reference_depth(checkpoint: Path, frame: np.ndarray, resolution: int = RES) -> np.ndarray:
    """The model run directly, through transformers' own processor, then the documented
    post-processing: bilinear resize to the frame size, min-max to [0, 1]."""
    from transformers import AutoImageProcessor, AutoModelForDepthEstimation

    processor = AutoImageProcessor.from_pretrained(str(checkpoint), local_files_only=True)
    model = AutoModelForDepthEstimation.from_pretrained(str(checkpoint), local_files_only=True).eval()
    pv = processor(images=[frame], size={"height": resolution, "width": resolution}, return_tensors="pt").pixel_values
    with torch.inference_mode():
        raw = model(pixel_values=pv).predicted_depth.float()
    h, w = frame.shape[:2]
    d = F.interpolate(raw[:, None], size=(h, w), mode="bilinear", align_corners=False,
                      antialias=raw.shape[-1] * raw.shape[-2] > h * w)[0, 0]
    return ((d - d.min()) / (d.max() - d.min())).numpy()


def test_preprocessing_matches_the_image_processor(checkpoint):
    from transformers import AutoImageProcessor

    processor = AutoImageProcessor.from_pretrained(str(checkpoint), local_files_only=True)
    for resolution, (h, w) in [(RES, (SIZE, SIZE)), (42, (24, 40)), (518, (256, 256)), (252, (96, 160))]:
        model = load_depth_model(config_for(checkpoint, resolution=resolution))
        frames = [synthetic_frame(s, h, w) for s in range(3)]
        ours = model.preprocess(frames)
        theirs = processor(images=frames, size={"height": resolution, "width": resolution},
                           return_tensors="pt").pixel_values
        assert ours.shape == theirs.shape, (resolution, h, w)
        assert ours.shape[-1] % 14 == 0 and ours.shape[-2] % 14 == 0
        torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-6)


def test_stored_depth_equals_the_model_run_directly(checkpoint, tmp_path):
    samples = [make_sample("ep0", [1, 2, 3]), make_sample("ep1", [4, 5], fmt="png")]
    stage = DepthStage(config_for(checkpoint), tmp_path / "cache")
    out = list(stage.process(samples))
    assert [s.key for s in out] == ["ep0", "ep1"]
    for sample in out:
        blobs = sample.per_frame[DEPTH_SUFFIX]
        assert len(blobs) == sample.num_frames
        for frame_bytes, blob in zip(sample.frames, blobs):
            stored = decode_depth(blob)
            assert stored.shape == (SIZE, SIZE) and stored.dtype == np.float32
            assert stored.min() == 0.0 and stored.max() == 1.0
            expected = reference_depth(checkpoint, decode_frame(frame_bytes))
            # Quantisation bound, plus float slack: transformers' processor and ours differ in the
            # last bits of the resize (atol 1e-6 above), which the model can amplify slightly.
            assert np.abs(stored - expected).max() <= PNG16_MAX_ERROR + 2e-5
        meta = sample.meta["depth"]
        assert meta["frames"] == sample.num_frames and meta["flat_frames"] == 0
        assert 0 < meta["raw_min"] < meta["raw_max"] and 0 < meta["mean"] < 1
        assert meta["resolution"] == RES and meta["store"] == "png16" and meta["model"] == stage.fingerprint
    assert stage.ranges["src"].frames == 5
    stage.close()


def test_counts_are_exact_cold_then_zero_warm(checkpoint, tmp_path):
    # 4 episodes, 9 frames, 5 unique: repeats within an episode and across episodes.
    seeds = [[1, 2, 1], [2, 3], [4, 1], [5, 5]]

    def samples():
        return [make_sample(f"ep{i}", s) for i, s in enumerate(seeds)]

    cold = DepthStage(config_for(checkpoint, batch_size=3), tmp_path / "cache")
    first = list(cold.process(samples()))
    assert cold.stats == {"frames": 9, "computed": 5, "cache_hits": 4}
    assert cold.model.frames_inferred == 5 and cold.model.batches == 2  # batches of 3 across episodes
    assert cold.model.forward_passes == 5  # one per frame: results never depend on the batch
    cold.close()

    warm = DepthStage(config_for(checkpoint, batch_size=3), tmp_path / "cache")
    second = list(warm.process(samples()))
    assert warm.stats == {"frames": 9, "computed": 0, "cache_hits": 9}
    assert warm.model is None  # a warm rebuild never even loads the model
    assert [s.per_frame[DEPTH_SUFFIX] for s in second] == [s.per_frame[DEPTH_SUFFIX] for s in first]
    assert [s.meta["depth"] for s in second] == [s.meta["depth"] for s in first]
    # Equal frames carry equal depth, wherever they are.
    assert first[0].per_frame[DEPTH_SUFFIX][0] == first[0].per_frame[DEPTH_SUFFIX][2] == first[2].per_frame[DEPTH_SUFFIX][1]
    report = warm.report()
    assert report["ranges"]["src"]["frames"] == 9 and report["computed"] == 0
    warm.close()


def test_streams_in_order_with_bounded_lookahead(checkpoint, tmp_path):
    pulled = []

    def source():
        for i in range(12):
            pulled.append(i)
            yield make_sample(f"ep{i:02d}", [100 + i])  # one unique frame per episode

    stage = DepthStage(config_for(checkpoint, batch_size=4), tmp_path / "cache", max_pending=64)
    it = stage.process(source())
    first = next(it)
    # The first episode comes out as soon as its batch (filled by the next 3 episodes) has run.
    assert first.key == "ep00" and len(pulled) == 4
    rest = list(it)
    assert [s.key for s in [first, *rest]] == [f"ep{i:02d}" for i in range(12)]
    assert stage.model.batches == 3 and stage.stats["computed"] == 12

    # Warm episodes stuck behind one waiting for a batch are bounded by max_pending.
    pulled.clear()
    bounded = DepthStage(config_for(checkpoint, batch_size=64), tmp_path / "cache", max_pending=3)

    def mixed():
        yield make_sample("new", [999])
        for i in range(10):
            pulled.append(i)
            yield make_sample(f"warm{i}", [100 + i])

    it = bounded.process(mixed())
    assert next(it).key == "new" and len(pulled) == 3  # ran a partial batch rather than hold more
    assert [s.key for s in it] == [f"warm{i}" for i in range(10)]
    assert bounded.stats == {"frames": 11, "computed": 1, "cache_hits": 10}
    stage.close()
    bounded.close()


def test_a_changed_model_or_resolution_invalidates(checkpoint, tmp_path):
    cache = tmp_path / "cache"
    samples = lambda: [make_sample("ep0", [1, 2]), make_sample("ep1", [3])]  # noqa: E731
    base = DepthStage(config_for(checkpoint), cache)
    list(base.process(samples()))
    assert base.stats["computed"] == 3

    other = save_tiny_checkpoint(tmp_path / "other-weights", seed=1)
    assert model_fingerprint(other) != model_fingerprint(checkpoint)
    retrained = DepthStage(config_for(other), cache)
    list(retrained.process(samples()))
    assert retrained.stats["computed"] == 3

    bigger = DepthStage(config_for(checkpoint, resolution=42), cache)
    list(bigger.process(samples()))
    assert bigger.stats["computed"] == 3

    # Only the processor config changed: a different fingerprint too.
    edited = save_tiny_checkpoint(tmp_path / "edited-processor", seed=0)
    cfg = json.loads((edited / "preprocessor_config.json").read_text())
    cfg["image_std"] = [0.5, 0.5, 0.5]
    (edited / "preprocessor_config.json").write_text(json.dumps(cfg))
    assert model_fingerprint(edited) != model_fingerprint(checkpoint)

    again = DepthStage(config_for(checkpoint), cache)
    list(again.process(samples()))
    assert again.stats["computed"] == 0 and again.stats["cache_hits"] == 3
    for s in (base, retrained, bigger, again):
        s.close()


def test_a_missing_model_gives_the_download_command(tmp_path):
    missing = tmp_path / "Depth-Anything-V2-Small-hf"
    with pytest.raises(DepthModelError) as err:
        DepthStage(DepthConfig(model=missing, device="cpu"), tmp_path / "cache")
    msg = str(err.value)
    assert str(missing) in msg
    assert f"hf download depth-anything/Depth-Anything-V2-Small-hf --local-dir {missing}" in msg

    missing.mkdir()
    (missing / "config.json").write_text("{}")
    with pytest.raises(DepthModelError, match=r"missing preprocessor_config\.json, model\.safetensors"):
        load_depth_model(DepthConfig(model=missing, device="cpu"))


def test_config_is_validated():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="multiple of 14.*use 504 or 518"):
        DepthConfig(model="m", resolution=512)
    with pytest.raises(ValidationError, match="device"):
        DepthConfig(model="m", device="gpu")
    with pytest.raises(ValidationError, match="extra"):
        DepthConfig(model="m", batchsize=4)
    assert DepthConfig(model="~/m").model == Path("~/m").expanduser()
    assert DepthConfig(model="m").resolution == 518


def test_png16_round_trip_error_is_bounded():
    rng = np.random.default_rng(0)
    d = rng.random((17, 23)).astype(np.float32)
    d[0, 0], d[0, 1] = 0.0, 1.0
    back = decode_depth(encode_depth(d))
    assert back.shape == d.shape and back.dtype == np.float32
    assert np.abs(back - d).max() <= PNG16_MAX_ERROR + 1e-7
    assert back[0, 0] == 0.0 and back[0, 1] == 1.0
    with pytest.raises(Exception, match="16-bit grey depth PNG"):
        decode_depth(encode_frame(synthetic_frame(0), "png"))


def test_an_undecodable_frame_names_the_sample_and_frame(checkpoint, tmp_path):
    from uniskill_data.stages.depth import DepthError

    bad = make_sample("ep-bad", [1, 2])
    bad.frames[1] = b"not an image"
    stage = DepthStage(config_for(checkpoint), tmp_path / "cache")
    with pytest.raises(DepthError, match=r"sample ep-bad: frame 1: not a decodable JPEG/PNG"):
        list(stage.process([make_sample("ep-ok", [3]), bad]))
    stage.close()


def test_a_flat_prediction_is_stored_as_zeros_and_counted(tmp_path):
    from safetensors.torch import load_file, save_file

    flat = save_tiny_checkpoint(tmp_path / "flat")
    weights = load_file(flat / "model.safetensors")
    weights["head.conv3.weight"].zero_()  # the output is relu(bias): the same value everywhere
    save_file(weights, flat / "model.safetensors", metadata={"format": "pt"})
    stage = DepthStage(config_for(flat), tmp_path / "cache")
    (out,) = stage.process([make_sample("ep0", [1, 2])])
    assert all(np.all(decode_depth(b) == 0.0) for b in out.per_frame[DEPTH_SUFFIX])
    assert out.meta["depth"]["flat_frames"] == 2 and out.meta["depth"]["raw_min"] == out.meta["depth"]["raw_max"]
    stage.close()


def test_the_cache_key_names_device_dtype_and_library_versions(checkpoint, tmp_path, monkeypatch):
    import importlib.metadata

    import transformers

    real = importlib.metadata.version
    samples = lambda: [make_sample("ep0", [1, 2])]  # noqa: E731
    first = DepthStage(config_for(checkpoint), tmp_path / "cache")
    list(first.process(samples()))
    variant = first.space.variant
    assert f"/cpu/fp32/torch-{real('torch')}/transformers-{transformers.__version__}" in variant
    first.close()

    monkeypatch.setattr(importlib.metadata, "version",
                        lambda name: "99.0" if name == "transformers" else real(name))
    upgraded = DepthStage(config_for(checkpoint), tmp_path / "cache")
    list(upgraded.process(samples()))
    assert upgraded.stats["computed"] == 2 and upgraded.stats["cache_hits"] == 0  # never another version's entry
    upgraded.close()
