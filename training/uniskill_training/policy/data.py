"""Demo windows for behaviour cloning, read with lerobot's own ``LeRobotDataset`` (its
``delta_timestamps`` give the observation, action and partner horizons; no reader of ours).

Each sample, at frame t of a demo:
- ``image``: the camera at the observation steps t-S+1 .. t, float [0, 1] (S, 3, H, W);
- ``partner``: the camera k frames after each observation step, I_min(t+k, last) (lerobot clamps
  a query past the episode's end to its last frame, as the paper's appendix C asks). It makes z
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


class DemoWindows(Dataset):
    """Every valid anchor of one or more demo datasets, in a fixed order."""

    def __init__(self, roots: list[str | Path], cfg: PolicyConfig):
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
        return {"image": frames[:s], "partner": frames[s:], "state": item[STATE], "action": item[ACTION],
                "action_is_pad": item["action_is_pad"], "episode_index": item["episode_index"],
                "frame_index": item["frame_index"], "set": n}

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
