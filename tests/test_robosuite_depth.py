"""`robosuite-demos --depth`: each camera's metric depth recorded into the LeRobot dataset and read
back by the `lerobot` source, checked against independent references: robosuite's own depth of
the same simulator state (a replay of the recorded actions, rendered with ``sim.render(depth=True)``
in OpenGL's bottom-up convention and converted with robosuite's ``get_real_depth_map``), and
lerobot's own ``LeRobotDataset`` reading the same files. One 32 px Lift/Panda episode (seconds)."""

from __future__ import annotations

import numpy as np
import pytest

SIZE = 32
CAMERA = "agentview"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from uniskill_data.errors import MissingDependencyError
    from uniskill_data.robosuite.record import import_lerobot_dataset, record_demos

    try:
        import_lerobot_dataset()
    except MissingDependencyError as exc:
        pytest.skip(f"lerobot's dataset module is unusable here: {exc}")
    root = tmp_path_factory.mktemp("depth") / "lift"
    return record_demos("Lift", "Panda", 1, root, seed=0, cameras=[CAMERA], size=SIZE, max_attempts=3, depth=True)


def _source_episode(root):
    from uniskill_data.sources.lerobot import LeRobotOptions, LeRobotSource

    source = LeRobotSource(LeRobotOptions(path=str(root), embodiment="panda"))
    [ref] = list(source.list_episodes())
    return source.open_episode(ref)


def _reference_depth(root) -> list[np.ndarray]:
    """Metric depth per recorded frame from a replay: the frame before each recorded action."""
    from robosuite.utils.camera_utils import get_real_depth_map

    from uniskill_data.robosuite.replay import load_actions, load_env_spec, load_episode_row
    from uniskill_data.robosuite.envs import make_env
    from uniskill_data.robosuite.rollout import reset, restore

    spec = load_env_spec(root).model_copy(update={"depth": False})  # the reference renders it itself
    row = load_episode_row(root, 0)
    env = make_env(spec)
    maps = []
    try:
        reset(env, row["seed"])
        restore(env, np.asarray(row["initial_state"]))
        for action in load_actions(root, 0):
            _, zbuf = env.sim.render(camera_name=CAMERA, width=SIZE, height=SIZE, depth=True)
            maps.append(get_real_depth_map(env.sim, zbuf)[::-1].astype(np.float64))  # OpenGL rows are bottom-up
            env.step(action)
    finally:
        env.close()
    return maps


@pytest.mark.timeout(300)
def test_recorded_depth_is_robosuites_depth_of_the_same_state(recorded):
    episode = _source_episode(recorded.root)
    assert episode.depth is not None
    got = list(episode.depth())
    ref = _reference_depth(recorded.root)
    assert len(got) == len(ref) == episode.num_frames == recorded.frames
    for t, (g, r) in enumerate(zip(got, ref)):
        assert g.shape == r.shape == (SIZE, SIZE) and g.dtype == np.float32
        near = r < 65.0  # beyond 65.535 m the stored code saturates
        assert near.mean() > 0.9
        # uint16 millimetres: at most half a step of rounding (plus float32)
        assert np.abs(g[near] - r[near]).max() <= 0.5e-3 + 1e-5, f"frame {t}"
    # The test can see a flip and a frame shift: both differ from the reference by far more.
    assert np.abs(got[0] - ref[0][::-1]).max() > 0.1
    assert np.abs(got[-1] - ref[0]).max() > 0.01


@pytest.mark.timeout(300)
def test_lerobot_reads_the_same_depth(recorded):
    from uniskill_data.robosuite.record import import_lerobot_dataset, repo_id

    ds = import_lerobot_dataset()(repo_id=repo_id("Lift", "Panda"), root=recorded.root)
    key = f"observation.depth.{CAMERA}"
    assert key in ds.meta.depth_keys and ds.features[key]["info"]["depth_unit"] == "mm"
    got = list(_source_episode(recorded.root).depth())
    for t in (0, len(got) // 2, len(got) - 1):
        theirs = ds[t][key].numpy().squeeze() / 1000.0  # lerobot returns millimetres
        assert np.array_equal(theirs.astype(np.float32), got[t]) or np.abs(theirs - got[t]).max() < 1e-6


def test_a_dataset_without_depth_says_so(tmp_path):
    import json

    from uniskill_data.sources.lerobot import LeRobotOptions, LeRobotSource

    (tmp_path / "meta").mkdir()
    features = {f"observation.images.{CAMERA}": {"dtype": "video", "shape": [SIZE, SIZE, 3]}}
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"features": features}))
    ok, why = LeRobotSource(LeRobotOptions(path=str(tmp_path), embodiment="panda")).has_depth()
    assert not ok and f"observation.depth.{CAMERA}" in why and "--depth" in why


@pytest.mark.timeout(300)
def test_build_from_source_stores_robosuites_inverse_depth(recorded, tmp_path):
    """``depth: {from: source}`` end to end: the shards' depth PNGs are min-max 1/z of robosuite's
    own depth (the replay reference), at the recorded size; the manifest names the provider."""
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.loader import PairDataset
    from uniskill_data.stages.depth import PNG16_MAX_ERROR

    cfg = load_pipeline(data={
        "sources": [{"kind": "lerobot", "name": "lift", "path": str(recorded.root), "embodiment": "panda"}],
        "frames": {"size": SIZE, "format": "png"},
        "pairs": {"sliding": True, "k_frames": 1},
        "depth": {"from": "source"},
    })
    manifest = run_build(cfg, tmp_path / "out", workers=1, progress=False)
    assert manifest.report.depth == {"frames": recorded.frames, "computed": 0, "cache_hits": 0}
    assert manifest.sources[0].extra["depth"]["provider"] == "source"
    ref = _reference_depth(recorded.root)
    seen = 0
    for pair in PairDataset(tmp_path / "out", mode="fixed"):
        t = int(pair["t"])
        inv = 1.0 / ref[t]
        expected = (inv - inv.min()) / (inv.max() - inv.min())
        # Rounding z to mm moves 1/z by at most 0.5e-3 / z_min^2; min-max divides that by the span
        # of 1/z, and it can reach the value and both ends of the range (3x). A flipped, shifted
        # or non-inverted map is off by tenths.
        tol = 3 * 0.5e-3 / ref[t].min() ** 2 / (inv.max() - inv.min()) + PNG16_MAX_ERROR
        assert np.abs(pair["depth_t"].numpy() - expected).max() < tol, f"frame {t}"
        seen += 1
    assert seen == manifest.totals.pairs >= recorded.frames - 1
