"""Demo windows for behaviour cloning, read with lerobot's own ``LeRobotDataset`` (its
``delta_timestamps`` give the observation, action and partner horizons; no reader of ours).

Each sample, at frame t of a demo:
- ``image``: the camera at the observation steps t-S+1 .. t, float [0, 1] (S, 3, H, W);
- ``partner``: the camera k frames after each observation step, I_min(t+k, last) (lerobot clamps
  a query past the episode's end to its last frame, as the paper's appendix C asks). An
  observation step before the episode's start is frame 0 repeated, and so is its partner, frame k. It makes z
  (skill conditioning) or is the goal image (GCBC, hindsight relabelling with the same k that
  inference uses: "all other aspects identical");
- ``state`` (S, D), ``action`` (horizon, A) from t-S+1 on, and ``action_is_pad``.

Anchors are every frame but each episode's last ``horizon - n_action_steps - n_obs_steps + 1``,
as lerobot's own training script drops them (their action chunks would be mostly padding).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from uniskill_training.errors import TrainError
from uniskill_training.policy.config import PolicyConfig
from uniskill_training.policy.model import ACTION, STATE


def open_demos(root: str | Path, cfg: PolicyConfig):
    """One LeRobotDataset with the horizons of ``cfg``; a clear error for what is not a demo set."""
    from uniskill_data.robosuite.record import import_lerobot_dataset

    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise TrainError(f"--demos {root}: not a LeRobot dataset (no meta/info.json); make one with "
                         "uniskill-data robosuite-demos")
    info = json.loads(info_path.read_text())
    features = info.get("features", {})
    for key in (cfg.camera, STATE, ACTION):
        if key not in features:
            raise TrainError(f"--demos {root}: no feature {key!r} (it has {', '.join(sorted(features))}); "
                             f"set camera= to one of its image keys")
    fps = info["fps"]
    s = cfg.n_obs_steps
    obs = [i / fps for i in range(1 - s, 1)]
    partner = [(i + cfg.skill_k) / fps for i in range(1 - s, 1)]
    LeRobotDataset = import_lerobot_dataset()
    ds = LeRobotDataset(f"local/{root.name}", root=root, delta_timestamps={
        cfg.camera: obs + partner, STATE: obs, ACTION: [i / fps for i in range(1 - s, 1 - s + cfg.horizon)]})
    return ds, fps


def lerobot_episodes(root: str | Path, camera: str | None = None, episodes: list[int] | None = None):
    """(episode index, uint8 (H, W, 3) frames, info) of a LeRobot dataset's ``camera`` (default: its
    first camera), read by lerobot's own LeRobotDataset. For prompts and ``skills extract``."""
    from uniskill_data.robosuite.record import import_lerobot_dataset

    root = Path(root)
    ds = import_lerobot_dataset()(f"local/{root.name}", root=root)
    cams = sorted(k for k, f in ds.meta.features.items() if f.get("dtype") in ("video", "image"))
    camera = camera or (cams[0] if cams else None)
    if camera not in cams:
        raise TrainError(f"{root}: no camera {camera!r} in this LeRobot dataset (it has {', '.join(cams) or 'none'})")
    eps = ds.meta.episodes
    for e in episodes if episodes is not None else range(len(eps)):
        if not 0 <= e < len(eps):
            raise TrainError(f"{root}: no episode {e} (it has {len(eps)})")
        lo, hi = eps["dataset_from_index"][e], eps["dataset_to_index"][e]
        items = [ds[i] for i in range(lo, hi)]
        frames = [(it[camera].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for it in items]
        info = {"camera": camera, "robot_type": ds.meta.robot_type, "fps": ds.meta.fps,
                "language": items[0].get("task") if items else None,
                "timestamps": np.array([float(it["timestamp"]) for it in items])}
        yield e, frames, info


def is_lerobot_dataset(path: str | Path) -> bool:
    return (Path(path) / "meta" / "info.json").is_file()


class SkillTable:
    """z looked up by (demo folder name, episode, frame), from ``skills extract RUN DEMOS --k-frames K``
    run on LeRobot demo folders: the documented fast path (un-augmented z, computed once)."""

    def __init__(self, paths: list[str | Path], k: int):
        import pyarrow.parquet as pq

        self.z: dict[tuple[str, str, int], np.ndarray] = {}
        self.runs = set()
        for path in paths:
            try:
                table = pq.read_table(path)
            except Exception as exc:  # noqa: BLE001 - any unreadable file: one line naming it
                raise TrainError(f"--skills-table {path}: not a parquet file from skills extract ({exc})") from None
            meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
            if meta.get("k_frames") != str(k):
                raise TrainError(f"--skills-table {path}: extracted with --k-frames {meta.get('k_frames')}, the policy "
                                 f"uses skill_k={k}; extract again with --k-frames {k}")
            self.runs.add(meta.get("run"))
            cols = table.select(["source", "episode_id", "t"]).to_pydict()
            z = np.asarray(table.column("z").combine_chunks().flatten()).reshape(len(table), -1).astype(np.float32)
            for i, key in enumerate(zip(cols["source"], cols["episode_id"], cols["t"], strict=True)):
                self.z[key] = z[i]

    def get(self, source: str, episode: int, frames: list[int]) -> torch.Tensor:
        try:
            return torch.from_numpy(np.stack([self.z[(source, f"episode_{episode:06d}", t)] for t in frames]))
        except KeyError as exc:
            raise TrainError(f"--skills-table has no z for {source} episode {episode} frame {exc.args[0][2]}; "
                             f"extract it from that demo folder") from None


class DemoWindows(Dataset):
    """Every valid anchor of one or more demo datasets, in a fixed order."""

    def __init__(self, roots: list[str | Path], cfg: PolicyConfig, skill_table: SkillTable | None = None):
        self.table = skill_table
        if not roots:
            raise TrainError("--demos: give at least one LeRobot dataset")
        self.cfg = cfg
        self.sets, self.index, fps = [], [], set()
        drop = cfg.horizon - cfg.n_action_steps - cfg.n_obs_steps + 1
        for n, root in enumerate(roots):
            ds, f = open_demos(root, cfg)
            fps.add(f)
            self.sets.append(ds)
            eps = ds.meta.episodes
            for lo, hi in zip(eps["dataset_from_index"], eps["dataset_to_index"], strict=True):
                self.index += [(n, i) for i in range(lo, max(lo + 1, hi - drop))]
        if len(fps) > 1:
            raise TrainError(f"--demos: datasets disagree on fps ({sorted(fps)}); k is counted in frames")
        self.fps = fps.pop()
        self.roots = [str(r) for r in roots]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        n, j = self.index[i]
        item = self.sets[n][j]
        frames = item[self.cfg.camera]  # (2S, 3, H, W): observation steps, then their partners
        s = self.cfg.n_obs_steps
        partner = frames[s:].clone()
        pad = item[f"{self.cfg.camera}_is_pad"][:s]
        if pad.any():  # before the episode's start lerobot repeats frame 0: its partner is frame k, as
            first = int((~pad).nonzero()[0])  # at inference, where the first observation is repeated
            partner[:first] = partner[first]
        out = {"image": frames[:s], "partner": partner, "state": item[STATE], "action": item[ACTION],
               "action_is_pad": item["action_is_pad"], "episode_index": item["episode_index"],
               "frame_index": item["frame_index"], "set": n}
        if self.table is not None:
            t = int(item["frame_index"])
            out["skill"] = self.table.get(Path(self.roots[n]).name, int(item["episode_index"]),
                                          [max(t - i, 0) for i in reversed(range(s))])
        return out

    def stats(self) -> dict[str, dict[str, list[float]]]:
        """Min and max of state and action over every dataset (lerobot's own stats.json)."""
        out = {}
        for key in (STATE, ACTION):
            lo = np.min([np.asarray(d.meta.stats[key]["min"], dtype=np.float64) for d in self.sets], axis=0)
            hi = np.max([np.asarray(d.meta.stats[key]["max"], dtype=np.float64) for d in self.sets], axis=0)
            out[key] = {"min": lo.tolist(), "max": hi.tolist()}
        return out


class ResumableSampler(torch.utils.data.Sampler):
    """An endless stream of seeded per-epoch permutations that starts after ``start`` samples.
    The loop counts what it consumed (step x batch size), so a resumed run starts where the
    checkpoint was taken, whatever the loader had prefetched."""

    def __init__(self, n: int, seed: int, start: int = 0):
        self.n, self.seed, self.start = n, seed, start

    def __iter__(self):
        epoch, offset = divmod(self.start, self.n)
        while True:
            order = torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed * 100003 + epoch))
            for k in range(offset, self.n):
                yield int(order[k])
            epoch, offset = epoch + 1, 0

    def __len__(self) -> int:
        return self.n
