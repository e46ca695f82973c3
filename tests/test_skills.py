"""skills extract (one row per frame, the right t and partner) and skills eval (a known
clustering is recovered; shuffled labels give chance)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.conftest import pipeline_dict
from tests.test_train import MICRO, one_thread  # noqa: F401 (the fixture, for this module too)
from uniskill_data.cli import main
from uniskill_training.evaluate import cluster_score, kmeans, matched_accuracy, tsne


def write_skills(path, z, labels, embodiments, episodes):
    n = len(z)
    table = pa.table({
        "episode_id": pa.array(episodes), "source": pa.array(["s"] * n), "embodiment": pa.array(embodiments),
        "camera": pa.array(["default"] * n), "language": pa.array(labels), "t": pa.array(np.arange(n)),
        "t_partner": pa.array(np.arange(n)), "timestamp": pa.array(np.arange(n) / 10.0),
        "z": pa.FixedSizeListArray.from_arrays(pa.array(z.astype(np.float32).reshape(-1)), z.shape[1]),
    })
    pq.write_table(table, path)
    return path


def synthetic(seed=0, per_episode=10):
    """4 tasks x 3 arms x 3 episodes; z = the task's centre + noise, the arm plays no part."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 1, (4, 16)) * 4
    z, lab, emb, eps = [], [], [], []
    for task in range(4):
        for arm in range(3):
            for e in range(3):
                z.append(centres[task] + rng.normal(0, 1, (per_episode, 16)))
                lab += [f"task{task}"] * per_episode
                emb += [f"arm{arm}"] * per_episode
                eps += [f"t{task}a{arm}e{e}"] * per_episode
    return np.concatenate(z), np.array(lab), np.array(emb), eps


def test_matched_accuracy_maps_clusters_one_to_one():
    # cluster ids are arbitrary: a relabelled perfect clustering is 1.0; two labels in one cluster are not
    assert matched_accuracy(np.array([2, 2, 0, 0, 1]), np.array(["a", "a", "b", "b", "c"])) == 1.0
    assert matched_accuracy(np.array([0, 0, 0, 1]), np.array(["a", "a", "b", "b"])) == 0.75


def test_eval_recovers_a_known_clustering_and_shuffled_labels_give_chance(tmp_path, capsys):
    z, lab, emb, eps = synthetic()
    path = write_skills(tmp_path / "s.parquet", z, list(lab), list(emb), eps)
    assert main(["skills", "eval", str(path), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frames"] == 360 and res["episodes"] == 36
    assert res["label"]["per_frame"]["accuracy"] == 1.0 and res["label"]["episode_mean"]["accuracy"] == 1.0
    assert res["label"]["per_frame"]["chance"] == 0.25
    # the arm is not in z: k-means by arm is near chance (1/3)
    arm = res["embodiment"]["per_frame"]
    assert arm["chance"] == pytest.approx(1 / 3) and arm["accuracy"] < arm["chance"] + 0.15
    # the same z with the labels shuffled: nothing to recover
    rng = np.random.default_rng(1)
    shuffled = [cluster_score(z, rng.permutation(lab), seed=s)["accuracy"] for s in range(3)]
    assert max(shuffled) < 0.25 + 0.1


def test_kmeans_restarts_are_seeded():
    z, lab, _, _ = synthetic(seed=3)
    assert np.array_equal(kmeans(z, 4, seed=5), kmeans(z, 4, seed=5))


def test_tsne_keeps_separated_clusters_apart_and_plots(tmp_path, capsys):
    z, lab, emb, eps = synthetic(per_episode=4)
    y = tsne(z, perplexity=20, iters=300)
    assert y.shape == (len(z), 2)
    assert matched_accuracy(kmeans(y, 4), lab) == 1.0
    path = write_skills(tmp_path / "s.parquet", z, list(lab), list(emb), eps)
    assert main(["skills", "eval", str(path), "--plot", str(tmp_path / "tsne.png")]) == 0
    out = capsys.readouterr().out
    assert "by language" in out and "by embodiment" in out
    from PIL import Image

    assert Image.open(tmp_path / "tsne.png").size[0] > 100


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 1-step run (no depth) and the 15 fps clips it was built from."""
    from tests.fixtures.videos import write_video
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_training.loop import train

    root = tmp_path_factory.mktemp("skills")
    times = {}
    for i in range(2):
        times[f"clip{i}.mp4"] = write_video(root / "in" / f"clip{i}.mp4", 30 + 6 * i, fps=15, size=(48, 64))
    data = pipeline_dict(root / "in", pairs={"per_episode": 4}, frames={"size": 32})
    run_build(load_pipeline(data=data), root / "ds", workers=1, progress=False)
    train(root / "ds", root / "run", config="skills_tiny", overrides=MICRO + ["isd.depth=false"], max_steps=1,
          progress=False)
    return root, times


@pytest.mark.timeout(300)
def test_extract_gives_one_row_per_frame_with_t_and_k(trained, tmp_path, capsys):
    root, times = trained
    out = tmp_path / "z.parquet"
    assert main(["skills", "extract", str(root / "run"), str(root / "ds"), "--out", str(out), "--k-frames", "5"]) == 0
    t = pq.read_table(out).to_pydict()
    assert len(t["t"]) == 30 + 36  # every stored frame
    for ep, n in (("clip0.mp4", 30), ("clip1.mp4", 36)):
        rows = [i for i, e in enumerate(t["episode_id"]) if e == ep]
        assert [t["t"][i] for i in rows] == list(range(n))
        assert [t["t_partner"][i] for i in rows] == [min(f + 5, n - 1) for f in range(n)]  # I_min(t+k, last)
        np.testing.assert_allclose([t["timestamp"][i] for i in rows], times[ep], atol=1e-6)
    assert all(len(z) == 8 for z in t["z"]) and pq.read_schema(out).field("z").type == pa.list_(pa.float32(), 8)
    assert set(t["embodiment"]) == {"human"} and set(t["source"]) == {"video_folder"}

    # a video file, with k in seconds: the first frame at least 0.5 s later (8 frames at 15 fps)
    out2 = tmp_path / "v.parquet"
    assert main(["skills", "extract", str(root / "run"), str(root / "in" / "clip1.mp4"), "--out", str(out2),
                 "--k-seconds", "0.5"]) == 0
    v = pq.read_table(out2).to_pydict()
    ts = times["clip1.mp4"]
    want = [next((j for j in range(i, 36) if ts[j] >= ts[i] + 0.5 - 1e-9), 35) for i in range(36)]
    assert v["t"] == list(range(36)) and v["t_partner"] == want and want[0] == 8
    # a folder of videos: every file
    assert main(["skills", "extract", str(root / "run"), str(root / "in"), "--out", str(tmp_path / "f.parquet")]) == 0
    assert pq.read_table(tmp_path / "f.parquet").num_rows == 66


def test_extract_from_videos_with_a_depth_run_is_refused(trained):
    from uniskill_training.errors import TrainError
    from uniskill_training.extract import clips

    root, _ = trained
    with pytest.raises(TrainError, match="videos have no depth maps"):
        list(clips(root / "in", with_depth=True))


def test_eval_fsd_scores_the_built_pairs_against_the_copy_baseline(trained, capsys):
    """The copy baseline's MSE equals one computed here from the built pairs' frames."""
    from uniskill_data import PairDataset

    root, _ = trained
    assert main(["skills", "eval-fsd", str(root / "run"), str(root / "ds"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    pairs = list(PairDataset(root / "ds", mode="fixed", shuffle=False))
    assert res["pairs"] == len(pairs) == 8
    mse = [np.mean((p["frame_t"].numpy() / 255.0 - p["frame_tk"].numpy() / 255.0) ** 2) for p in pairs]  # 32 px: no resize
    assert res["copy_baseline"]["mse"] == pytest.approx(float(np.mean(mse)), rel=1e-5)
    assert res["copy_baseline"]["psnr"] == pytest.approx(float(np.mean(10 * np.log10(1 / np.array(mse)))), rel=1e-5)
    assert res["fsd"]["mse"] > 0 and isinstance(res["fsd_better"], bool)
