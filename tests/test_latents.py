"""VAE latents through the per-frame model stage: a tiny random-init AutoencoderKL saved with
save_pretrained and loaded through the same path as real weights. The stored latent against
diffusers' own encode of the trainer's collated frame, exact cache counts, cache misses for other
weights, batch-independent shards, the loader, validate, and the trainer's choice between stored
latents and on-the-fly encoding."""

from __future__ import annotations

import hashlib
import io
import json
import logging
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import pipeline_dict
from tests.test_depth_stage import make_sample, save_tiny_checkpoint
from uniskill_data import PairDataset
from uniskill_data.build import run_build
from uniskill_data.config import LatentsConfig, load_pipeline
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard
from uniskill_data.stages.latents import (
    LATENT_SUFFIX,
    LatentsStage,
    VAEModelError,
    decode_latent,
    vae_fingerprint,
)
from uniskill_data.stages.transforms import decode_frame
from uniskill_data.validate import validate_dataset

FP16_RTOL = 2.0**-10  # one fp16 rounding of the stored value
SIZE = 32  # stored frame size (make_sample's frames)


def tiny_vae(seed: int = 0, channels=(16, 32)):
    from diffusers import AutoencoderKL

    torch.manual_seed(seed)
    return AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4, block_out_channels=channels,
                         layers_per_block=1, norm_num_groups=8, down_block_types=("DownEncoderBlock2D",) * len(channels),
                         up_block_types=("UpDecoderBlock2D",) * len(channels))


def save_tiny_vae(directory: Path, seed: int = 0) -> Path:
    tiny_vae(seed).save_pretrained(directory)
    return directory


@pytest.fixture(scope="module")
def vae_path(tmp_path_factory) -> Path:
    return save_tiny_vae(tmp_path_factory.mktemp("tiny-vae") / "vae")


def cfg_for(model: Path, **kw) -> LatentsConfig:
    return LatentsConfig(model=model, resolution=kw.pop("resolution", SIZE), device="cpu", threads=1,
                         batch_size=kw.pop("batch_size", 4), **kw)


def reference_latent(model: Path, frame: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """diffusers' own encode of the frame as the trainer collates it (uniskill_training.data)."""
    from diffusers import AutoencoderKL

    from uniskill_training.data import to_tensors

    vae = AutoencoderKL.from_pretrained(str(model)).eval()
    x = to_tensors([{"frame_t": torch.from_numpy(frame), "frame_tk": torch.from_numpy(frame)}], resolution, False)["frame_t"]
    with torch.no_grad():
        dist = vae.encode(x * 2 - 1).latent_dist
    return (dist.mean[0] * vae.config.scaling_factor).numpy(), dist.logvar[0].numpy()


@pytest.mark.parametrize("resolution", [SIZE, 16])  # as stored, and resized first
def test_stored_latent_equals_the_vae_encode_of_the_stored_frame(vae_path, tmp_path, resolution):
    stage = LatentsStage(cfg_for(vae_path, resolution=resolution), tmp_path / "cache")
    out = list(stage.process([make_sample("ep0", [1, 2, 3]), make_sample("ep1", [4, 5], fmt="png")]))
    assert [s.key for s in out] == ["ep0", "ep1"]
    for sample in out:
        blobs = sample.per_frame[LATENT_SUFFIX]
        assert len(blobs) == sample.num_frames
        for frame_bytes, blob in zip(sample.frames, blobs):
            stored = decode_latent(blob)
            assert stored.dtype == np.float16 and list(stored.shape) == [4, resolution // 2, resolution // 2]
            mean, _ = reference_latent(vae_path, decode_frame(frame_bytes), resolution)
            assert np.abs(mean).max() > 0.01  # a real signal, not zeros
            np.testing.assert_allclose(stored.astype(np.float32), mean, rtol=FP16_RTOL, atol=1e-4)
        assert sample.meta["latents"] == stage.info()
    assert stage.info()["scale"] == pytest.approx(0.18215) and stage.info()["shape"] == [4, resolution // 2, resolution // 2]
    stage.close()


def test_logvar_is_stored_after_the_mean(vae_path, tmp_path):
    stage = LatentsStage(cfg_for(vae_path, logvar=True, dtype="fp32"), tmp_path / "cache")
    (out,) = stage.process([make_sample("ep0", [7])])
    stored = decode_latent(out.per_frame[LATENT_SUFFIX][0])
    assert stored.dtype == np.float32 and stored.shape == (2, 4, 16, 16) and stage.info()["shape"] == [2, 4, 16, 16]
    mean, logvar = reference_latent(vae_path, decode_frame(out.frames[0]), SIZE)
    np.testing.assert_allclose(stored[0], mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stored[1], logvar, rtol=1e-5, atol=1e-5)
    stage.close()


def test_counts_cold_then_warm_and_another_vae_misses(vae_path, tmp_path):
    seeds = [[1, 2, 1], [2, 3], [4, 1], [5, 5]]  # 9 frames, 5 unique

    def run(model, cache="cache", **kw):
        stage = LatentsStage(cfg_for(model, batch_size=3, **kw), tmp_path / cache)
        out = list(stage.process([make_sample(f"ep{i}", s) for i, s in enumerate(seeds)]))
        stage.close()
        return stage, out

    cold, first = run(vae_path)
    assert cold.stats == {"frames": 9, "computed": 5, "cache_hits": 4}
    assert cold.model.forward_passes == 5 and cold.model.batches == 2
    warm, second = run(vae_path)
    assert warm.stats == {"frames": 9, "computed": 0, "cache_hits": 9} and warm.model is None
    assert [s.per_frame[LATENT_SUFFIX] for s in second] == [s.per_frame[LATENT_SUFFIX] for s in first]

    other = save_tiny_vae(tmp_path / "other-vae", seed=1)  # same architecture, other weights
    assert vae_fingerprint(tiny_vae(1)) != vae_fingerprint(tiny_vae(0))
    retrained, third = run(other)
    assert retrained.stats["computed"] == 5
    assert third[0].per_frame[LATENT_SUFFIX][0] != first[0].per_frame[LATENT_SUFFIX][0]
    assert run(vae_path, dtype="fp32")[0].stats["computed"] == 5  # the stored dtype is in the key
    assert run(vae_path, resolution=16)[0].stats["computed"] == 5

    # An FSD / InstructPix2Pix checkpoint folder (vae/ inside) is the same VAE: the cache is warm.
    ckpt = tmp_path / "instruct-pix2pix"
    shutil.copytree(vae_path, ckpt / "vae")
    (ckpt / "unet").mkdir()
    assert run(ckpt)[0].stats == {"frames": 9, "computed": 0, "cache_hits": 9}


def test_fingerprint_is_of_the_weights_in_memory_and_on_disk(vae_path):
    from uniskill_data.stages.latents import load_vae

    assert vae_fingerprint(load_vae(vae_path)) == vae_fingerprint(tiny_vae(0))  # what the trainer compares


def test_missing_weights_say_how_to_get_them(tmp_path):
    missing = tmp_path / "instruct-pix2pix"
    with pytest.raises(VAEModelError) as err:
        LatentsStage(cfg_for(missing), tmp_path / "cache")
    assert str(missing) in str(err.value)
    assert "hf download timbrooks/instruct-pix2pix --include 'vae/*'" in str(err.value)
    (missing / "vae").mkdir(parents=True)
    (missing / "vae" / "config.json").write_text("{}")
    with pytest.raises(VAEModelError, match=r"no weights \(diffusion_pytorch_model\.safetensors"):
        LatentsStage(cfg_for(missing), tmp_path / "cache")


def test_config_is_validated():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="multiple of 8.*use 256 or 264"):
        LatentsConfig(model="m", resolution=260)
    with pytest.raises(ValidationError, match="extra"):
        LatentsConfig(model="m", scaling=0.2)
    with pytest.raises(ValidationError, match="dtype"):
        LatentsConfig(model="m", dtype="int8")
    c = LatentsConfig(model="m")
    assert (c.resolution, c.dtype, c.scale, c.logvar) == (256, "fp16", None, False)


# --- through the build -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def latent_build(video_dir, vae_path, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("latentbuild")
    depth = save_tiny_checkpoint(tmp / "depth-model")
    data = pipeline_dict(
        video_dir["root"], pairs={"per_episode": 3}, frames={"size": SIZE},
        depth={"model": str(depth), "resolution": 28, "batch_size": 8, "device": "cpu", "threads": 1},
        latents={"model": str(vae_path), "resolution": SIZE, "batch_size": 8, "device": "cpu", "threads": 1},
    )
    cfg = load_pipeline(data=data)
    cold = run_build(cfg, tmp / "cold", workers=1, progress=False, depth_cache=tmp / "cache")
    return cfg, tmp, cold


def stored(out):
    m, root = load_manifest(out)
    return [ep for s in m.shards for ep in iter_shard(root / s.path)]


def test_build_stores_a_latent_per_frame_beside_depth(latent_build, vae_path):
    _, tmp, cold = latent_build
    eps = stored(tmp / "cold")
    unique = {hashlib.sha256(decode_frame(b).tobytes()).digest() for ep in eps for b in ep.frames}
    for name in ("latents", "depth"):
        counts = getattr(cold.report, name)
        assert counts == {"frames": cold.totals.frames, "computed": len(unique), "cache_hits": cold.totals.frames - len(unique)}
    assert cold.latents.model == vae_fingerprint(tiny_vae(0)) and cold.latents.shape == [4, 16, 16]
    for ep in eps:
        assert len(ep.per_frame[LATENT_SUFFIX]) == len(ep.per_frame["depth.png"]) == len(ep.frames)
        assert "000000.latent" not in ep.arrays  # a per-frame .npy is not an episode array
    # The latent of a stored frame is the VAE's encode of that frame.
    ep = eps[0]
    mean, _ = reference_latent(vae_path, decode_frame(ep.frames[5]), SIZE)
    np.testing.assert_allclose(decode_latent(ep.per_frame[LATENT_SUFFIX][5]).astype(np.float32), mean,
                               rtol=FP16_RTOL, atol=1e-4)
    assert validate_dataset(tmp / "cold").ok
    from uniskill_data.summary import summarize

    n, u = cold.totals.frames, len(unique)
    assert f"latents   {n} frames: {u} computed, {n - u} cache hits (VAE {cold.latents.model}, fp16 [4, 16, 16])" in summarize(cold, tmp / "cold")


def test_warm_rebuild_computes_none_and_batch_size_changes_no_byte(latent_build):
    cfg, tmp, cold = latent_build
    warm = run_build(cfg, tmp / "warm", workers=1, progress=False, depth_cache=tmp / "cache")
    n = cold.totals.frames
    assert warm.report.latents == warm.report.depth == {"frames": n, "computed": 0, "cache_hits": n}
    assert [s.sha256 for s in warm.shards] == [s.sha256 for s in cold.shards]
    data = cfg.resolved()
    data["latents"]["batch_size"] = 1
    bs1 = run_build(load_pipeline(data=data), tmp / "bs1", workers=1, progress=False,
                    depth_cache=tmp / "cache-bs1")  # cold: every unique frame through both models
    assert bs1.report.latents["computed"] == cold.report.latents["computed"]
    assert [s.sha256 for s in bs1.shards] == [s.sha256 for s in cold.shards]


def test_loader_yields_latents(latent_build):
    _, tmp, cold = latent_build
    item = next(iter(PairDataset(tmp / "cold", mode="random")))
    for k in ("latent_t", "latent_tk"):
        assert item[k].dtype == torch.float16 and tuple(item[k].shape) == (4, 16, 16)
    assert "latent_logvar_t" not in item
    assert "latent_t" not in next(iter(PairDataset(tmp / "cold", with_latents=False)))


def _rewrite_member(shard: Path, suffix: str, blob: bytes) -> None:
    """Replace the first member ending in ``suffix`` (a shard as ShardWriter writes it)."""
    with tarfile.open(shard) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar.getmembers()]
    done = False
    with tarfile.open(shard, "w", format=tarfile.GNU_FORMAT) as tar:
        for m, data in members:
            if not done and m.name.endswith(suffix):
                data, done = blob, True
                m.size = len(data)
            tar.addfile(m, io.BytesIO(data))


def test_validate_catches_a_latent_of_the_wrong_shape(latent_build, tmp_path):
    from uniskill_data.stages.latents import encode_latent

    _, tmp, _ = latent_build
    ds = tmp_path / "ds"
    shutil.copytree(tmp / "cold", ds)
    manifest = json.loads((ds / "manifest.json").read_text())
    shard = ds / manifest["shards"][0]["path"]
    _rewrite_member(shard, "000003.latent.npy", encode_latent(np.zeros((4, 8, 8), np.float16)))
    # Keep the checksums right, so that only the shape check can catch it.
    manifest["shards"][0]["bytes"] = shard.stat().st_size
    manifest["shards"][0]["sha256"] = hashlib.sha256(shard.read_bytes()).hexdigest()
    (ds / "manifest.json").write_text(json.dumps(manifest))
    res = validate_dataset(ds)
    assert len(res.problems) == 1, res.problems
    assert "000003.latent.npy is float16 [4, 8, 8], the manifest says float16 [4, 16, 16]" in res.problems[0]
    assert res.problems[0].startswith(f"shard {manifest['shards'][0]['path']}: sample e0000000")


# --- the trainer -------------------------------------------------------------------------------

MICRO_LATENT = [
    "init=random", "data.image_size=32", "data.batch_size=4", "data.num_workers=0", "data.shuffle_buffer=16",
    "isd.resnet_layers=1", "isd.tokens=4", "isd.dim=32", "isd.blocks=1", "isd.skill_dim=8", "isd.depth=false",
    "fsd.space=latent", "fsd.unet.block_out_channels=[8,16]", "fsd.unet.cross_attention=[false,true]",
    "fsd.unet.cross_attention_dim=32", "fsd.vae.block_out_channels=[8,16]", "fsd.sample_steps=2", "log_every=1",
    "sample_every=0", "ckpt_every=1000",
]


@pytest.fixture(scope="module")
def trainer_vae(tmp_path_factory):
    """The VAE the trainer builds for MICRO_LATENT (init=random: seeded by the config), on disk."""
    from uniskill_training.config import load_config, read_yaml
    from uniskill_training.model import SkillModel

    cfg = load_config(read_yaml("skills_tiny"), MICRO_LATENT)
    torch.manual_seed(cfg.seed)  # as train() does before building the model
    path = tmp_path_factory.mktemp("trainer-vae") / "vae"
    SkillModel(cfg).fsd.vae.save_pretrained(path)
    return path


def _train_counting_encodes(ds, run, monkeypatch, caplog) -> tuple[int, str]:
    from uniskill_training import fsd
    from uniskill_training.loop import train

    calls = []
    real = fsd.FSD.encode
    monkeypatch.setattr(fsd.FSD, "encode", lambda self, image: calls.append(len(image)) or real(self, image))
    with caplog.at_level(logging.INFO, logger="uniskill_training"):
        train(ds, run, config="skills_tiny", overrides=MICRO_LATENT, max_steps=2, progress=False)
    said = [r.getMessage() for r in caplog.records if r.name == "uniskill_training" and "latents" in r.getMessage()]
    assert len(said) == 1, said  # once, at start
    return len(calls), said[0]


def _build_with(vae: Path, video_dir, out: Path):
    data = pipeline_dict(video_dir["root"], pairs={"per_episode": 3}, frames={"size": 32},
                         latents={"model": str(vae), "resolution": 32, "device": "cpu", "threads": 1})
    return run_build(load_pipeline(data=data), out, workers=1, progress=False, depth_cache=out.parent / "cache")


@pytest.mark.timeout(300)
def test_trainer_uses_stored_latents_of_its_own_vae(trainer_vae, video_dir, tmp_path, monkeypatch, caplog):
    m = _build_with(trainer_vae, video_dir, tmp_path / "ds")
    encodes, said = _train_counting_encodes(tmp_path / "ds", tmp_path / "run", monkeypatch, caplog)
    assert encodes == 0, "the trainer ran the VAE although the dataset holds its latents"
    assert "using the dataset's stored latents" in said and m.latents.model in said


@pytest.mark.timeout(300)
def test_trainer_encodes_on_the_fly_for_another_vae_and_says_why(video_dir, tmp_path, monkeypatch, caplog):
    other = tiny_vae(seed=5, channels=(8, 16))  # the trainer's architecture, other weights
    other.save_pretrained(tmp_path / "other-vae")
    m = _build_with(tmp_path / "other-vae", video_dir, tmp_path / "ds")
    encodes, said = _train_counting_encodes(tmp_path / "ds", tmp_path / "run", monkeypatch, caplog)
    assert encodes == 2 * 2  # I_t and I_t+k, each of the 2 steps
    assert "encoding latents on the fly: its latents were made by another VAE" in said and m.latents.model in said


def test_depth_cache_keys_are_those_of_the_depth_stage_before_it_was_generalised(tmp_path):
    """An existing depth cache stays warm: an entry written at the key the old depth stage
    computed (spelled out here from its code: sha256 of the checkpoint files' names and bytes,
    the variant string, blake2b of the frame) is a hit for the stage today."""
    from importlib.metadata import version

    from uniskill_data.depth_cache import CachedDepth, CacheSpace, DepthCache
    from uniskill_data.stages.depth import DEPTH_SUFFIX, DepthConfig, DepthStage

    ckpt = save_tiny_checkpoint(tmp_path / "depth")
    h = hashlib.sha256()
    for p in sorted(ckpt.iterdir()):
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    old = CacheSpace(model=h.hexdigest()[:32], resolution=28,
                     variant=f"bilinear-minmax-v2/png16/cpu/fp32/torch-{version('torch')}/transformers-{version('transformers')}")
    sample = make_sample("ep0", [3])
    rgb = decode_frame(sample.frames[0])
    key = hashlib.blake2b(np.asarray(rgb.shape, np.int64).tobytes() + b"uint8" + rgb.tobytes(), digest_size=16).digest()
    with DepthCache(tmp_path / "cache") as cache:
        cache.put_many(old, [(key, CachedDepth(b"sentinel", 0.0, 1.0, 0.5))])
    stage = DepthStage(DepthConfig(model=ckpt, resolution=28, device="cpu"), tmp_path / "cache")
    (out,) = stage.process([sample])
    assert stage.space == old and stage.stats == {"frames": 1, "computed": 0, "cache_hits": 1}
    assert out.per_frame[DEPTH_SUFFIX] == [b"sentinel"]
    stage.close()


def test_inspect_logs_the_decoded_latent_beside_the_frame(latent_build, vae_path):
    from diffusers import AutoencoderKL
    from rerun.chunk import RrdReader

    from uniskill_data.stages.latents import latent_previewer
    from uniskill_data.viz.rerun_export import export

    _, tmp, cold = latent_build
    export(tmp / "cold", tmp / "l.rrd", limit=1, latents_preview=True)
    paths = {c.entity_path for c in RrdReader(tmp / "l.rrd").stream()}
    assert "/episodes/video_folder/0/latent_preview" in paths and "/episodes/video_folder/0/frame" in paths
    blob = stored(tmp / "cold")[0].per_frame[LATENT_SUFFIX][2]
    vae = AutoencoderKL.from_pretrained(str(vae_path)).eval()
    with torch.no_grad():
        ref = vae.decode(torch.from_numpy(decode_latent(blob).astype(np.float32))[None] / vae.config.scaling_factor).sample[0]
    ref = ((ref.clamp(-1, 1) + 1) * 127.5).permute(1, 2, 0).numpy()
    img = latent_previewer(cold)(blob)
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8
    assert np.abs(img.astype(np.float32) - ref).max() <= 0.51


def test_build_without_the_vae_weights_fails_with_the_command(video_dir, tmp_path, capsys):
    import yaml

    from uniskill_data.cli import main

    pipe = tmp_path / "p.yaml"
    pipe.write_text(yaml.safe_dump(pipeline_dict(video_dir["root"], latents={"model": "weights/instruct-pix2pix"})))
    code = main(["build", str(pipe), "--out", str(tmp_path / "out"), "--workers", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and f"no VAE directory at {tmp_path / 'weights' / 'instruct-pix2pix'}" in err
    assert "hf download timbrooks/instruct-pix2pix --include 'vae/*'" in err and "Traceback" not in err
