"""The skill trainer (training/uniskill_training): shapes and gradient flow, CFG dropout rates,
exact resume, the run folder, and the errors for missing weights and missing depth."""

from __future__ import annotations

import json

import pytest
import torch

from tests.conftest import pipeline_dict
from uniskill_data.build import run_build
from uniskill_data.cli import main
from uniskill_data.config import load_pipeline
from uniskill_training.config import load_config, read_yaml
from uniskill_training.losses import cfg_masks

# skills_tiny made smaller still, so that a CPU step takes well under a second in CI.
MICRO = [
    "init=random", "data.image_size=32", "data.batch_size=4", "data.num_workers=0", "data.shuffle_buffer=16",
    "isd.resnet_layers=1", "isd.tokens=4", "isd.dim=32", "isd.blocks=1", "isd.depth_dim=8", "isd.skill_dim=8",
    "fsd.unet.block_out_channels=[8,16]", "fsd.unet.cross_attention=[false,true]", "fsd.unet.cross_attention_dim=32",
    "fsd.vae.block_out_channels=[8,16]", "fsd.sample_steps=2", "log_every=1", "sample_every=0", "optim.warmup_steps=2",
]


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread: on a loaded 2-core machine, two spinning OpenMP threads make a step many
    times slower, not faster."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def micro(*more: str):
    return load_config(read_yaml("skills_tiny"), MICRO + list(more))


def fake_batch(n: int = 4, size: int = 32, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"frame_t": torch.rand(n, 3, size, size, generator=g), "frame_tk": torch.rand(n, 3, size, size, generator=g),
            "depth_t": torch.rand(n, size, size, generator=g), "depth_tk": torch.rand(n, size, size, generator=g)}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Four 2-3 s clips at 15 fps, built at 32 px without depth: 12 pairs, 3 batches of 4."""
    from tests.fixtures.videos import write_video

    root = tmp_path_factory.mktemp("trainds")
    for i in range(4):
        write_video(root / "in" / f"clip{i}.mp4", 32 + 4 * i, fps=15, size=(48, 64))
    data = pipeline_dict(root / "in", pairs={"per_episode": 3}, frames={"size": 32}, shards={"max_bytes": 1024})
    run_build(load_pipeline(data=data), root / "ds", workers=1, progress=False)
    return root / "ds"


@pytest.mark.parametrize("space", ["pixel", "latent"])
def test_shapes_and_fsd_loss_trains_isd(space):
    from uniskill_training.model import SkillModel

    cfg = micro(f"fsd.space={space}")
    torch.manual_seed(0)
    model = SkillModel(cfg)
    batch = fake_batch()
    assert model.skills(batch).shape == (4, cfg.isd.skill_dim)
    before = {k: v.detach().clone() for k, v in model.isd.named_parameters()}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    loss = model(batch, torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    # the diffusion loss reaches every part of ISD: ResNet, depth tokens, transformer, head
    for name in ("backbone.conv1.weight", "depth_embed.weight", "blocks.0.temporal.in_proj_weight", "head.weight"):
        assert model.isd.get_parameter(name).grad.abs().sum() > 0, name
    opt.step()
    changed = [k for k, v in model.isd.named_parameters() if not torch.equal(v, before[k])]
    assert "backbone.conv1.weight" in changed and "head.weight" in changed
    if space == "latent":  # the VAE is frozen: no gradient, not in training mode
        assert all(p.grad is None for p in model.fsd.vae.parameters()) and not model.fsd.vae.training
    pred = model.predict({k: v[:2] for k, v in batch.items()}, torch.Generator().manual_seed(1))
    assert pred.shape == (2, 3, 32, 32) and 0 <= pred.min() and pred.max() <= 1


def test_dropping_z_for_every_pair_cuts_isd_off():
    """The CFG masks are applied: with z always replaced by the null token ISD gets no gradient."""
    from uniskill_training.model import SkillModel

    torch.manual_seed(0)
    model = SkillModel(micro("fsd.drop_image=0", "fsd.drop_skill=1", "fsd.drop_both=0"))
    model(fake_batch(), torch.Generator().manual_seed(0)).backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.isd.parameters())
    assert model.fsd.null_skill.grad.abs().sum() > 0


def test_z_depends_on_both_frames_and_time_is_causal():
    from uniskill_training.isd import STBlock

    block = STBlock(16, 4, 2.0, 0.0).eval()
    x = torch.randn(2, 2, 5, 16)
    # (random changes: a constant shift of a frame would vanish in the LayerNorms and prove nothing)
    y = x.clone()
    y[:, 1] += torch.randn(2, 5, 16)  # change only the later frame
    # the earlier frame's tokens never see the later frame; the later frame's do see the earlier
    assert torch.allclose(block(x)[:, 0], block(y)[:, 0], atol=1e-6)
    y = x.clone()
    y[:, 0] += torch.randn(2, 5, 16)
    assert not torch.allclose(block(x)[:, 1], block(y)[:, 1], atol=1e-3)


def test_cfg_dropout_rates_over_many_draws():
    cfg = micro().fsd
    n = 200_000
    img, z = cfg_masks(n, cfg, torch.Generator().manual_seed(0))
    shares = {"image only": (img & ~z), "z only": (z & ~img), "both": (img & z), "neither": (~img & ~z)}
    expected = {"image only": 0.05, "z only": 0.05, "both": 0.05, "neither": 0.85}
    for name, mask in shares.items():
        p = expected[name]
        sigma = (p * (1 - p) / n) ** 0.5
        assert abs(mask.float().mean().item() - p) < 5 * sigma, name
    # other rates are honoured too, not hard-wired
    img, z = cfg_masks(n, micro("fsd.drop_image=0.2", "fsd.drop_skill=0", "fsd.drop_both=0.1").fsd,
                       torch.Generator().manual_seed(1))
    assert abs((img & ~z).float().mean() - 0.2) < 0.005 and (z & ~img).sum() == 0
    assert abs((img & z).float().mean() - 0.1) < 0.005


def _state(run):
    from uniskill_training import checkpoint

    return checkpoint.load(checkpoint.latest(run))


def _losses(run):
    return [json.loads(x)["loss"] for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.timeout(300)
def test_resume_is_exact_and_run_folder_layout(dataset, tmp_path):
    from uniskill_training.loop import train

    sets = MICRO + ["isd.depth=false", "data.num_workers=1", "ckpt_every=2", "keep_checkpoints=2", "sample_every=3",
                    "sample_pairs=2"]
    # 12 pairs / batch 4 = 3 batches an epoch: 5 steps cross an epoch boundary, the stop at 2 does not
    train(dataset, tmp_path / "straight", config="skills_tiny", overrides=sets, max_steps=5, progress=False)
    train(dataset, tmp_path / "resumed", config="skills_tiny", overrides=sets, max_steps=2, progress=False)
    assert _state(tmp_path / "resumed")["step"] == 2
    train(dataset, tmp_path / "resumed", overrides=sets, max_steps=5, progress=False)  # config from RUN
    a, b = _state(tmp_path / "straight"), _state(tmp_path / "resumed")
    assert a["step"] == b["step"] == 5
    la, lb = a["ranks"][0]["loader"], b["ranks"][0]["loader"]
    assert (la["epoch"], la["batches"]) == (lb["epoch"], lb["batches"]) == (1, 2)
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert torch.equal(a["ranks"][0]["generator"], b["ranks"][0]["generator"])
    assert _losses(tmp_path / "straight") == _losses(tmp_path / "resumed")  # bit for bit, every step
    run = tmp_path / "straight"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step-0000004.pt", "step-0000005.pt"]
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 6))
    assert set(rows[0]) == {"step", "epoch", "loss", "lr", "pairs_per_s", "data_wait"}
    assert 0 <= rows[-1]["data_wait"] <= 1 and rows[-1]["pairs_per_s"] > 0
    assert rows[0]["lr"] == pytest.approx(3e-4 * 2 / 3) and rows[1]["lr"] == pytest.approx(3e-4)  # warm-up 2
    from PIL import Image

    grids = sorted(p.name for p in (run / "samples").iterdir())
    assert grids == ["step-3.png"]
    assert Image.open(run / "samples" / "step-3.png").size == (3 * 32, 2 * 32)  # I_t | predicted | true
    saved = load_config(read_yaml(run / "config.yaml"))
    assert saved.isd.depth is False and saved.max_steps == 5


def test_resume_refuses_another_model(dataset, tmp_path):
    from uniskill_training.errors import TrainError
    from uniskill_training.loop import train

    sets = MICRO + ["isd.depth=false"]
    train(dataset, tmp_path / "run", config="skills_tiny", overrides=sets, max_steps=1, progress=False)
    with pytest.raises(TrainError, match=r"isd\.dim differ"):
        train(dataset, tmp_path / "run", overrides=sets + ["isd.dim=64"], max_steps=2, progress=False)


def test_manifest_without_depth_is_refused(dataset, tmp_path, capsys):
    code = main(["train", "skills", str(dataset), "--out", str(tmp_path / "run"), "--config", "skills_tiny",
                 *sum((["--set", s] for s in MICRO), [])])
    err = capsys.readouterr().err
    assert code == 2 and "build with depth: or set isd.depth=false" in err and str(dataset) in err
    assert not (tmp_path / "run").exists()


def test_missing_weights_say_how_to_get_them(dataset, tmp_path, capsys):
    code = main(["train", "skills", str(dataset), "--out", str(tmp_path / "run"), "--config", "skills_paper",
                 "--set", f"weights.resnet18={tmp_path}/nope.pth", "--set", f"weights.instruct_pix2pix={tmp_path}/nope"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "weights.resnet18" in err and "torchvision.models.resnet18(weights='IMAGENET1K_V1')" in err
    assert "weights.instruct_pix2pix" in err and "huggingface-cli download timbrooks/instruct-pix2pix" in err
    assert "--set init=random" in err
    assert not (tmp_path / "run").exists()


def test_pretrained_resnet_weights_are_loaded_from_the_local_file(tmp_path):
    from torchvision.models import resnet18

    from uniskill_training.model import SkillModel

    torch.manual_seed(123)
    ref = resnet18(weights=None)
    torch.save(ref.state_dict(), tmp_path / "r18.pth")
    cfg = micro("init=pretrained", f"weights.resnet18={tmp_path}/r18.pth", "fsd.space=pixel")
    model = SkillModel(cfg)
    assert torch.equal(model.isd.backbone.layer1[0].conv1.weight, ref.layer1[0].conv1.weight)


@pytest.mark.timeout(300)
def test_trains_and_extracts_with_depth_end_to_end(tmp_path, capsys):
    """A dataset built with depth: (a tiny random Depth-Anything, as the depth tests use) trains
    with isd.depth=true through the CLI, and extract reads the stored depth back."""
    import pyarrow.parquet as pq

    from tests.fixtures.videos import write_video
    from tests.test_depth_stage import RES, save_tiny_checkpoint

    for i in range(2):
        write_video(tmp_path / "in" / f"clip{i}.mp4", 30, fps=15, size=(48, 64))
    model = save_tiny_checkpoint(tmp_path / "depth-model")
    data = pipeline_dict(tmp_path / "in", pairs={"per_episode": 4}, frames={"size": 32},
                         depth={"model": str(model), "resolution": RES, "batch_size": 16, "device": "cpu", "threads": 1})
    run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False, depth_cache=tmp_path / "cache")
    sets = sum((["--set", s] for s in MICRO), [])
    assert main(["train", "skills", str(tmp_path / "ds"), "--out", str(tmp_path / "run"), "--config", "skills_tiny",
                 *sets, "--max-steps", "1", "-q"]) == 0
    assert load_config(read_yaml(tmp_path / "run" / "config.yaml")).isd.depth is True
    out = tmp_path / "z.parquet"
    assert main(["skills", "extract", str(tmp_path / "run"), str(tmp_path / "ds"), "--out", str(out)]) == 0
    assert pq.read_table(out).num_rows == 60
    capsys.readouterr()


def test_the_trainer_package_is_uniskill_training_from_the_training_folder():
    from pathlib import Path

    import uniskill_training

    repo = Path(__file__).resolve().parent.parent
    assert Path(uniskill_training.__file__).parent == repo / "training" / "uniskill_training"
    # packaged from training/ as uniskill_training; no plain `training` package to install and clash
    import tomllib

    find = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    assert "training" in find["where"] and not any(p.startswith("training") for p in find["include"])
    assert not (repo / "training" / "__init__.py").exists()
