"""Log a built dataset to Rerun, straight from the shards.

Entity layout (one recording, application id ``uniskill-data``)::

    episodes/<source>/<n>/frame      every stored frame, on the ``frame`` (source index) and
                                     ``time`` (seconds) timelines, JPEG/PNG bytes as stored
    episodes/<source>/<n>/depth      the depth map, when the dataset has one
    episodes/<source>/<n>/info       TextDocument: episode id, camera, embodiment, fps, language
    pairs/<source>/<n>/frame_t       each pair's two frames, on the ``pair`` timeline ...
    pairs/<source>/<n>/frame_tk
    pairs/<source>/<n>/k_seconds     ... with k as scalars (k_frames too) and a text summary
    pairs/<source>/<n>/k_frames
    pairs/<source>/<n>/info
    dataset/manifest                 TextDocument: the summary of the manifest

Frames are logged as ``EncodedImage`` with the stored bytes: nothing is decoded or re-encoded.
"""

from __future__ import annotations

from pathlib import Path

from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard
from uniskill_data.summary import summarize

_MEDIA = {"jpg": "image/jpeg", "png": "image/png"}


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def log_dataset(rec, dataset: str | Path, limit: int | None = None) -> dict:
    """Log up to ``limit`` episodes of ``dataset`` to the recording stream ``rec``."""
    import rerun as rr

    manifest, root = load_manifest(dataset)
    rec.log("dataset/manifest", rr.TextDocument(summarize(manifest, root), media_type="text/plain"), static=True)
    episodes = pairs = 0
    per_source: dict[str, int] = {}
    pair_counter = 0
    for shard in manifest.shards:
        for ep in iter_shard(root / shard.path, shard.path):
            if limit is not None and episodes >= limit:
                return {"episodes": episodes, "pairs": pairs}
            meta = ep.meta
            src = _safe(meta["source"])
            n = per_source.get(src, 0)
            per_source[src] = n + 1
            base = f"episodes/{src}/{n}"
            media = _MEDIA[meta["frame_format"]]
            rec.log(f"{base}/info", rr.TextDocument(_episode_text(meta, shard.path), media_type="text/markdown"), static=True)
            depth = ep.per_frame.get("depth.png")
            for i, blob in enumerate(ep.frames):
                rec.set_time("frame", sequence=int(meta["source_indices"][i]))
                rec.set_time("time", duration=float(meta["timestamps"][i]))
                rec.log(f"{base}/frame", rr.EncodedImage(contents=blob, media_type=media))
                if depth is not None:
                    rec.log(f"{base}/depth", rr.EncodedDepthImage(blob=depth[i], media_type="image/png", meter=65535.0))
            rec.reset_time()
            for t, j in meta["pairs"]:
                rec.set_time("pair", sequence=pair_counter)
                pair_counter += 1
                pbase = f"pairs/{src}/{n}"
                ts = meta["timestamps"]
                k_s = ts[j] - ts[t]
                k_f = meta["source_indices"][j] - meta["source_indices"][t]
                rec.log(f"{pbase}/frame_t", rr.EncodedImage(contents=ep.frames[t], media_type=media))
                rec.log(f"{pbase}/frame_tk", rr.EncodedImage(contents=ep.frames[j], media_type=media))
                rec.log(f"{pbase}/k_seconds", rr.Scalars(k_s))
                rec.log(f"{pbase}/k_frames", rr.Scalars(float(k_f)))
                rec.log(
                    f"{pbase}/info",
                    rr.TextDocument(
                        f"t={meta['source_indices'][t]} k={k_f} frames ({k_s:.3f} s)\n"
                        f"source={meta['source']} embodiment={meta['embodiment']} episode={meta['episode_id']}",
                        media_type="text/plain",
                    ),
                )
                pairs += 1
            rec.reset_time()
            episodes += 1
    return {"episodes": episodes, "pairs": pairs}


def _episode_text(meta: dict, shard: str) -> str:
    rows = [
        ("episode", meta["episode_id"]),
        ("source", meta["source"]),
        ("kind", meta.get("kind", "")),
        ("embodiment", meta["embodiment"]),
        ("camera", meta["camera"]),
        ("fps", f"{meta['fps']:.3f}"),
        ("frames", meta["num_frames"]),
        ("pairs", len(meta["pairs"])),
        ("language", meta.get("language") or ""),
        ("file", meta.get("path", "")),
        ("shard", shard),
    ]
    return "\n".join(f"- **{k}**: {v}" for k, v in rows)


def export(dataset: str | Path, save: str | Path | None = None, *, limit: int | None = None,
           spawn: bool = False, serve: bool = False) -> dict:
    import rerun as rr

    rec = rr.RecordingStream("uniskill-data", recording_id=str(Path(dataset).resolve()))
    # All sinks at once: each of rec.save / spawn / serve_grpc alone *replaces* the others.
    sinks, counts = [], {}
    if save:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save)))
    if spawn:
        rec.spawn(connect=False)  # start a viewer; the GrpcSink below connects to it
        sinks.append(rr.GrpcSink())
    if serve:
        server = rr.GrpcServerSink()
        counts["url"] = server.uri
        sinks.append(server)
    rec.set_sinks(*sinks)
    counts.update(log_dataset(rec, dataset, limit))
    rec.flush()
    if not (spawn or serve):
        rec.disconnect()
    return counts
