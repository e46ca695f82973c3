"""The policy stage: a skill- or goal-conditioned diffusion policy trained on real robosuite demos
(recorded with lerobot's own writer) and rolled out in real robosuite.

What each test would catch:
- the policy ignores its condition (z never reaches the global condition);
- the GCBC goal (and the skill partner) is not the frame k steps ahead, or is not clamped to the
  episode's last frame (checked on lossless frames that carry their own index);
- a prompt shorter than k breaks, or pairs with anything but its last frame;
- a resumed run differs from a straight one (model, optimiser, RNG, loader place);
- eval does not run end to end, or writes no JSON or video.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("lerobot")
pytest.importorskip("robosuite")

from tests.test_train import MICRO  # noqa: E402  the micro skill config of the trainer's tests

POLICY_MICRO = [
    "net.down_dims=[16,32]", "net.diffusion_step_embed_dim=8", "net.spatial_softmax_num_keypoints=4",
    "net.inference_steps=2", "batch_size=4", "num_workers=0", "log_every=1", "image_size=32", "crop=28",
    "ckpt_every=1000",
]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two real scripted Lift demos by Panda at 32 px, a build of them and a 1-step skill run."""
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.robosuite.record import record_demos
    from uniskill_training.loop import train

    root = tmp_path_factory.mktemp("policy")
    record_demos("Lift", "Panda", 2, root / "lift_panda", size=32, cameras=["agentview"])
    data = {"sources": [{"kind": "lerobot", "name": "lift", "path": str(root / "lift_panda"), "embodiment": "panda",
                         "cameras": ["observation.images.agentview"]}],
            "frames": {"size": 32}, "pairs": {"per_episode": 4}}
    run_build(load_pipeline(data=data), root / "ds", workers=1, progress=False)
    train(root / "ds", root / "skills", config="skills_tiny", overrides=MICRO + ["isd.depth=false"], max_steps=1,
          progress=False)
    return root


def _train(demos, out, steps, *more, conditioning="skill"):
    from uniskill_training.policy.loop import train_policy

    return train_policy([demos / "lift_panda"], out, skills=demos / "skills" if conditioning == "skill" else None,
                        config="policy_tiny", overrides=POLICY_MICRO + list(more), max_steps=steps,
                        conditioning=conditioning, progress=False)


@pytest.mark.timeout(600)
def test_changing_z_changes_the_predicted_actions(demos, tmp_path):
    from uniskill_training.policy.loop import load_policy
    from uniskill_training.policy.model import SKILL

    _train(demos, tmp_path / "p", 1)
    model, _ = load_policy(tmp_path / "p")
    from uniskill_training.policy.data import DemoWindows

    batch = torch.utils.data.default_collate([DemoWindows([demos / "lift_panda"], model.cfg)[i] for i in (0, 30)])
    pb = model.policy_batch({k: v for k, v in batch.items() if isinstance(v, torch.Tensor)})
    noise = torch.randn(2, model.cfg.horizon, 7, generator=torch.Generator().manual_seed(0))

    def actions(z):
        b = dict(pb)
        b[SKILL] = z
        return model.predict_chunk(b, noise=noise.clone())

    with torch.no_grad():
        same = actions(pb[SKILL]), actions(pb[SKILL])
        other = actions(pb[SKILL] + 3.0)
    assert torch.equal(same[0], same[1])  # the comparison below is not noise
    assert (other - same[0]).abs().max() > 1e-3


@pytest.mark.timeout(300)
def test_goal_and_skill_partner_are_the_frame_k_ahead_clamped_to_the_last(tmp_path):
    """Lossless (PNG) frames whose pixels spell their own episode frame index, written by lerobot."""
    from uniskill_data.robosuite.record import import_lerobot_dataset
    from uniskill_training.policy.config import load_policy_config
    from uniskill_training.policy.data import DemoWindows

    LeRobotDataset = import_lerobot_dataset()
    features = {"observation.images.agentview": {"dtype": "image", "shape": (16, 16, 3), "names": ["height", "width", "channels"]},
                "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
                "action": {"dtype": "float32", "shape": (7,), "names": [str(i) for i in range(7)]}}
    ds = LeRobotDataset.create(repo_id="t/markers", fps=20, features=features, root=tmp_path / "m", use_videos=False)
    lengths = [45, 30]
    for n in lengths:
        for t in range(n):
            ds.add_frame({"observation.images.agentview": np.full((16, 16, 3), 4 * t, np.uint8),
                          "observation.state": np.array([t, 0], np.float32), "action": np.zeros(7, np.float32),
                          "task": "x"})
        ds.save_episode()
    ds.finalize()
    cfg = load_policy_config({"image_size": 16, "crop": 16, "net": {"down_dims": [16, 32]}})
    windows = DemoWindows([tmp_path / "m"], cfg)
    drop = cfg.horizon - cfg.n_action_steps - cfg.n_obs_steps + 1
    assert len(windows) == sum(n - drop for n in lengths)
    seen = set()
    for i in range(len(windows)):
        item = windows[i]
        t, n = int(item["frame_index"]), lengths[int(item["episode_index"])]
        marker = lambda x: [int(round(float(f.mean()) * 255 / 4)) for f in x]  # noqa: E731
        assert marker(item["image"]) == [max(t - 1, 0), t]
        assert marker(item["partner"]) == [min(max(t - 1, 0) + 20, n - 1), min(t + 20, n - 1)]
        assert item["state"][:, 0].tolist() == [max(t - 1, 0), t]
        seen.add(min(t + 20, n - 1) == n - 1)
    assert seen == {True, False}  # both the clamped and the plain case were checked


@pytest.mark.timeout(300)
def test_a_prompt_shorter_than_k_pairs_every_frame_with_its_last(demos, tmp_path):
    from uniskill_training.policy.loop import load_policy
    from uniskill_training.policy.rollout import conditions

    _train(demos, tmp_path / "p", 1)
    model, _ = load_policy(tmp_path / "p")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for _ in range(5)]
    z = conditions(model, frames, k=20)
    x = torch.stack([torch.from_numpy(f).permute(2, 0, 1) for f in frames]).float() / 255
    want = model.skills(x, x[[4] * 5])
    assert z.shape == (5, want.shape[1])
    torch.testing.assert_close(z, want)
    longer = frames + [rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for _ in range(25)]
    z2 = conditions(model, longer, k=20)
    x2 = torch.stack([torch.from_numpy(f).permute(2, 0, 1) for f in longer]).float() / 255
    torch.testing.assert_close(z2[3], model.skills(x2[3:4], x2[23:24])[0])


@pytest.mark.timeout(900)
@pytest.mark.parametrize("conditioning", ["skill", "goal"])
def test_resume_is_exact(demos, tmp_path, conditioning):
    from uniskill_training import checkpoint

    _train(demos, tmp_path / "straight", 4, conditioning=conditioning)
    _train(demos, tmp_path / "resumed", 2, conditioning=conditioning)
    _train(demos, tmp_path / "resumed", 4, conditioning=conditioning)
    a = checkpoint.load(checkpoint.latest(tmp_path / "straight"))
    b = checkpoint.load(checkpoint.latest(tmp_path / "resumed"))
    assert a["step"] == b["step"] == 4
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    loss = lambda p: [json.loads(x)["loss"] for x in (p / "metrics.jsonl").read_text().splitlines()]  # noqa: E731
    assert loss(tmp_path / "straight") == loss(tmp_path / "resumed")


@pytest.mark.timeout(900)
def test_eval_runs_two_rollouts_and_writes_json_and_a_video(demos, tmp_path, capsys):
    import av

    from tests.fixtures.videos import write_video
    from uniskill_data.cli import main

    _train(demos, tmp_path / "p", 1)
    write_video(tmp_path / "prompt.mp4", 8, fps=20, size=(32, 32))  # shorter than k = 20
    code = main(["-q", "eval", "policy", str(tmp_path / "p"), "--prompt", str(tmp_path / "prompt.mp4"),
                 "--rollouts", "2", "--max-steps", "6", "--save-videos", str(tmp_path / "v"), "--json",
                 "--rerun", str(tmp_path / "eval.rrd")])
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["rollouts"] == 2 and 0.0 <= out["success_rate"] <= 1.0
    assert [e["seed"] for e in out["episodes"]] == [1_000_000, 1_000_001]
    videos = sorted((tmp_path / "v").glob("*.mp4"))
    assert len(videos) == 2
    with av.open(str(videos[0])) as c:
        frames = list(c.decode(video=0))
    assert len(frames) == 6 and (frames[0].width, frames[0].height) == (64, 32)
    from rerun.chunk import RrdReader  # rerun's own reader

    paths = {c.entity_path for c in RrdReader(tmp_path / "eval.rrd").stream()}
    assert {"/rollouts/prompt.mp4/seed_1000000/camera", "/rollouts/prompt.mp4/seed_1000001/prompt",
            "/rollouts/prompt.mp4/seed_1000000/outcome"} <= paths


def test_eval_refuses_a_seed_that_made_a_demo(demos, tmp_path):
    from uniskill_training.errors import TrainError
    from uniskill_training.policy.rollout import _check_seeds

    with pytest.raises(TrainError, match="made training demos"):
        _check_seeds([str(demos / "lift_panda")], 0, 5)


def test_skill_conditioning_without_a_skill_run_is_clear(demos, tmp_path):
    from uniskill_training.errors import TrainError
    from uniskill_training.policy.loop import train_policy

    with pytest.raises(TrainError, match="--skills RUN"):
        train_policy([demos / "lift_panda"], tmp_path / "p", config="policy_tiny", overrides=POLICY_MICRO,
                     max_steps=1, progress=False)
    with pytest.raises(TrainError, match="not a LeRobot dataset"):
        train_policy([tmp_path], tmp_path / "q", config="policy_tiny", overrides=POLICY_MICRO, max_steps=1,
                     conditioning="goal", progress=False)


@pytest.mark.timeout(600)
def test_skills_table_fast_path_gives_the_online_z(demos, tmp_path):
    """``skills extract RUN DEMOS`` then ``train policy --skills-table``: the z the policy trains on
    equals the frozen ISD's un-augmented z of the same frames (k = 20, clamped at the end)."""
    from uniskill_data.cli import main
    from uniskill_training.policy.data import DemoWindows, SkillTable
    from uniskill_training.policy.loop import load_policy

    table = tmp_path / "z.parquet"
    assert main(["-q", "skills", "extract", str(demos / "skills"), str(demos / "lift_panda"), "--out", str(table),
                 "--k-frames", "20"]) == 0
    _train(demos, tmp_path / "online", 1, "augment=false")
    model, _ = load_policy(tmp_path / "online")
    windows = DemoWindows([demos / "lift_panda"], model.cfg, SkillTable([table], 20))
    items = [windows[i] for i in (0, 17, len(windows) - 1)]
    batch = torch.utils.data.default_collate(items)
    online = model.skills(batch["image"].flatten(0, 1), batch["partner"].flatten(0, 1))
    torch.testing.assert_close(batch["skill"].flatten(0, 1), online, atol=1e-5, rtol=1e-4)
    from uniskill_training.errors import TrainError
    from uniskill_training.policy.loop import train_policy

    with pytest.raises(TrainError, match="augment=false"):
        train_policy([demos / "lift_panda"], tmp_path / "x", skill_tables=[table], config="policy_tiny",
                     overrides=POLICY_MICRO, max_steps=1, progress=False)
    out = train_policy([demos / "lift_panda"], tmp_path / "fast", skill_tables=[table], config="policy_tiny",
                       overrides=POLICY_MICRO + ["augment=false"], max_steps=1, progress=False)
    assert out["step"] == 1
