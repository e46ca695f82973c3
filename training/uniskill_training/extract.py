"""``skills extract``: z for every frame of a manifest, a video file or a folder of videos.

As in the paper's appendix C, frame t is paired with I_min(t+k, last): k in source frames
(``--k-frames``) or in seconds (``--k-seconds``, the first frame at least that much later), the
last frames of an episode pairing with its last frame. One parquet row per frame: episode_id,
source, embodiment, camera, language, t (source frame index), t_partner, timestamp and z (a
fixed-size list of float32).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uniskill_training import checkpoint
from uniskill_training.config import load_config, read_yaml
from uniskill_training.errors import TrainError


@dataclass
class Clip:
    """One episode to extract: its metadata, RGB frames, source indices and timestamps."""

    meta: dict
    frames: list[np.ndarray]
    index: np.ndarray  # source frame index of each frame
    timestamps: np.ndarray
    depth: list[np.ndarray] | None = None


def load_isd(run: str | Path, device: str = "cpu"):
    """The trained ISD of RUN's latest checkpoint (FSD is not built: no FSD weights needed)."""
    from uniskill_training.isd import ISD

    run = Path(run)
    state = checkpoint.load_latest(run, "train skills")
    cfg = load_config(read_yaml(run / "config.yaml"), where=str(run / "config.yaml"))
    isd = ISD(cfg.isd, cfg.data.image_size)
    isd.load_state_dict({k[len("isd."):]: v for k, v in state["model"].items() if k.startswith("isd.")})
    return isd.to(device).eval(), cfg


def partners(index: np.ndarray, offset: float) -> np.ndarray:
    """For each frame, the first frame whose index (source frame or time) is >= its own + offset,
    or the last frame when none is."""
    j = np.searchsorted(index, index + offset - 1e-9, side="left")
    return np.minimum(j, len(index) - 1)


def clips(path: str | Path, with_depth: bool, size: int = 256, camera: str | None = None) -> Iterator[Clip]:
    """Episodes of a manifest (its stored frames), of a LeRobot dataset (``camera``, default its
    first; rows are keyed by the folder's name, ``episode_NNNNNN`` and the frame index, which is
    how ``train policy --skills-table`` finds them) or of videos (each frame resized to ``size``
    as it is decoded, squashed as the build's default does, so a long video never sits in memory
    at full size)."""
    path = Path(path)
    if path.is_dir() and (path / "manifest.json").exists() or path.name == "manifest.json":
        yield from _manifest_clips(path, with_depth)
        return
    from uniskill_training.policy.data import is_lerobot_dataset

    if is_lerobot_dataset(path):
        yield from _lerobot_clips(path, with_depth, size, camera)
        return
    if with_depth:
        raise TrainError(f"{path}: videos have no depth maps and this run's ISD uses depth (isd.depth=true); "
                         "build them into a dataset with depth: and extract from its manifest")
    from uniskill_data.sources.video_folder import VIDEO_EXTENSIONS
    from uniskill_data.stages.transforms import FrameTransform
    from uniskill_data.video import video_episode

    fit = FrameTransform(size=size, aspect="squash")

    if path.is_file():
        files, root = [path], path.parent
    elif path.is_dir():
        files, root = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS), path
    else:
        raise TrainError(f"{path}: no such manifest, video file or folder")
    if not files:
        raise TrainError(f"{path}: no video files ({', '.join(VIDEO_EXTENSIONS)}) under this folder")
    for f in files:
        ep = video_episode(f, id=f.relative_to(root).as_posix(), source="video", embodiment="unknown")
        frames = [fit(f) for f in ep.frames()]
        ts = np.asarray(ep.timestamps, dtype=np.float64)[: len(frames)]
        meta = {"episode_id": ep.id, "source": ep.source, "embodiment": ep.embodiment, "camera": ep.camera,
                "language": ep.language}
        yield Clip(meta, frames, np.arange(len(frames)), ts)


def _lerobot_clips(path: Path, with_depth: bool, size: int, camera: str | None) -> Iterator[Clip]:
    from uniskill_training.policy.data import lerobot_episodes

    if with_depth:
        raise TrainError(f"{path}: this run's ISD uses depth (isd.depth=true) and a LeRobot dataset is read for its "
                         "RGB frames: build it with depth: and extract from the manifest")
    for e, frames, info in lerobot_episodes(path, camera):
        # frames stay at the dataset's size: to_tensors resizes them as the policy's online path does
        meta = {"episode_id": f"episode_{e:06d}", "source": path.name, "embodiment": info["robot_type"] or "unknown",
                "camera": info["camera"], "language": info["language"]}
        yield Clip(meta, frames, np.arange(len(frames)), info["timestamps"])


def _manifest_clips(path: Path, with_depth: bool) -> Iterator[Clip]:
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard
    from uniskill_data.stages.transforms import decode_frame

    manifest, root = load_manifest(path)
    for s in manifest.shards:
        for ep in iter_shard(root / s.path, s.path):
            m = ep.meta
            depth = None
            if with_depth:
                if "depth.png" not in ep.per_frame:
                    raise TrainError(f"{path}: shard {s.path} episode {m['episode_id']} has no depth maps and this "
                                     "run's ISD uses depth: build with depth: (or train with isd.depth=false)")
                from uniskill_data.stages.depth import decode_depth

                depth = [decode_depth(b) for b in ep.per_frame["depth.png"]]
            meta = {k: m.get(k) for k in ("episode_id", "source", "embodiment", "camera", "language")}
            yield Clip(meta, [decode_frame(b) for b in ep.frames], np.asarray(m["source_indices"]), ep.timestamps, depth)


@torch.no_grad()
def extract(run: str | Path, input_path: str | Path, out: str | Path, *, k_frames: int | None = None,
            k_seconds: float | None = None, batch_size: int = 64, device: str = "cpu", camera: str | None = None) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from uniskill_training.data import to_tensors

    if (k_frames is None) == (k_seconds is None):
        k_frames = 20 if k_seconds is None else k_frames
    isd, cfg = load_isd(run, device)
    columns: dict[str, list] = {k: [] for k in ("episode_id", "source", "embodiment", "camera", "language",
                                                "t", "t_partner", "timestamp")}
    zs: list[np.ndarray] = []
    episodes = 0
    for clip in clips(input_path, cfg.isd.depth, cfg.data.image_size, camera):
        key = clip.index if k_frames is not None else clip.timestamps
        j = partners(key, k_frames if k_frames is not None else k_seconds)
        for lo in range(0, len(j), batch_size):
            idx = range(lo, min(lo + batch_size, len(j)))
            items = [{"frame_t": torch.from_numpy(clip.frames[i]), "frame_tk": torch.from_numpy(clip.frames[j[i]]),
                      **({"depth_t": torch.from_numpy(clip.depth[i]), "depth_tk": torch.from_numpy(clip.depth[j[i]])}
                         if clip.depth is not None else {})} for i in idx]
            b = {k: v.to(device) for k, v in to_tensors(items, cfg.data.image_size, cfg.isd.depth).items()}
            zs.append(isd(b["frame_t"], b["frame_tk"], b.get("depth_t"), b.get("depth_tk")).float().cpu().numpy())
        for i in range(len(j)):
            for k, v in clip.meta.items():
                columns[k].append(v)
            columns["t"].append(int(clip.index[i]))
            columns["t_partner"].append(int(clip.index[j[i]]))
            columns["timestamp"].append(float(clip.timestamps[i]))
        episodes += 1
    z = np.concatenate(zs).astype(np.float32) if zs else np.zeros((0, cfg.isd.skill_dim), np.float32)
    types = {"t": pa.int64(), "t_partner": pa.int64(), "timestamp": pa.float64()}
    table = pa.table({**{k: pa.array(v, type=types.get(k, pa.string())) for k, v in columns.items()},
                      "z": pa.FixedSizeListArray.from_arrays(pa.array(z.reshape(-1)), cfg.isd.skill_dim)})
    table = table.replace_schema_metadata({"run": str(run), "k_frames": str(k_frames), "k_seconds": str(k_seconds)})
    pq.write_table(table, out)
    return {"rows": len(z), "episodes": episodes, "out": str(out)}
