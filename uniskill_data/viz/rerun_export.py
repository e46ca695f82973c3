"""Log a built dataset to Rerun, straight from the shards, with the pair layout of
``viz/blueprint.py``.

Entity layout (one recording, application id ``uniskill-data``)::

    episodes/<source>/<n>/frame      every stored frame, on the ``frame`` (source index) and
                                     ``time`` (seconds) timelines, JPEG/PNG bytes as stored
    episodes/<source>/<n>/depth      the depth map, when the dataset has one
    episodes/<source>/<n>/latent_preview  the VAE decoder's image of the stored latent (--latents-preview)
    episodes/<source>/<n>/info       TextDocument: episode id, camera, embodiment, fps, language
    episodes/<source>/<n>/strip      the episode strip (viz/strip.py), static: 8 evenly spaced frames
    episodes/<source>/<n>/strip/anchors  Points2D, static: every pair's anchor along the strip
    episodes/<source>/<n>/strip/pair     Boxes2D: the pair's span t..t+k, on ``pair`` (and ``time``)
    episodes/<source>/<n>/strip/cursor   LineStrips2D: the frame shown, on ``frame`` and ``time``
    pairs/<source>/<n>/frame_t       each pair's two frames, on the ``pair`` timeline (and at
    pairs/<source>/<n>/frame_tk      its anchor on ``frame`` and ``time``) ...
    pairs/<source>/<n>/depth_t       ... their depth maps, when the dataset has them ...
    pairs/<source>/<n>/depth_tk
    pairs/<source>/<n>/k_seconds     ... with k as scalars (k_frames too) and the pair's facts
    pairs/<source>/<n>/k_frames
    pairs/<source>/<n>/info
    rejects/<reason>/<source>/<n>/<i>/image  a pair the filters rejected (t | t+k), or a rejected frame,
    rejects/<reason>/<source>/<n>/<i>/info   and its facts with the reason; static. Those the build kept
                                     (``filters.write_rejects: true``: a few per reason and episode)
    dataset/manifest                 TextDocument: the summary of the manifest
    dataset/hist/<source>/k_seconds        BarChart: the k histogram of the source (manifest)
    dataset/hist/<source>/episode_seconds  BarChart: its episode-length histogram

``<n>`` is the episode's position within its source in the dataset (shard order), so it is the
same whether or not ``--source`` / ``--episode`` narrowed the recording. Frames are logged as
``EncodedImage`` with the stored bytes; only the strip and the rejects are images made here.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from pathlib import Path

from uniskill_data.errors import UniskillError
from uniskill_data.shards.manifest import Histogram, Manifest, load_manifest
from uniskill_data.shards.reader import StoredEpisode, iter_shard
from uniskill_data.summary import summarize
from uniskill_data.viz.blueprint import Reject, Selection, build_blueprint
from uniskill_data.viz.strip import episode_strip, side_by_side

_MEDIA = {"jpg": "image/jpeg", "png": "image/png"}
_SPAN, _ANCHOR, _CURSOR = (255, 127, 14), (44, 160, 44), (255, 255, 255)
_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def select_episodes(manifest: Manifest, root: Path, *, source: str | None = None, episode: str | None = None,
                    limit: int | None = None) -> Iterator[tuple[int, StoredEpisode]]:
    """(n, episode) in shard order, narrowed by source name and episode id, at most ``limit``."""
    names = [s.name for s in manifest.sources]
    if source is not None and source not in names:
        raise UniskillError(f"--source {source}: no such source in {root}; its sources: {', '.join(names)}")
    seen: dict[str, int] = {}
    taken = 0
    for shard in manifest.shards:
        for ep in iter_shard(root / shard.path, shard.path):
            if limit is not None and taken >= limit:
                return
            src = ep.meta["source"]
            n = seen.get(src, 0)
            seen[src] = n + 1
            if (source is None or src == source) and (episode is None or ep.meta["episode_id"] == episode):
                taken += 1
                yield n, ep


def _selection(n: int, ep: StoredEpisode) -> Selection:
    src = _safe(ep.meta["source"])
    rejects = tuple(Reject(path, reason, label) for path, reason, label, _, _ in stored_rejects(n, ep.meta))
    return Selection(f"pairs/{src}/{n}", f"episodes/{src}/{n}", "depth.png" in ep.per_frame, rejects)


def stored_rejects(n: int, meta: dict) -> Iterator[tuple[str, str, str, int, int | None]]:
    """(entity folder, reason, label, t, t+k or None) of each reject the build kept with the
    episode (``filters.rejects``: frame indices for a frame-level reason, [t, t+k] for a pair)."""
    stored = (meta.get("filters") or {}).get("rejects") or {}
    src = _safe(meta["source"])
    for reason in sorted(stored):
        for i, r in enumerate(stored[reason]):
            t, j = (int(r[0]), int(r[1])) if isinstance(r, list | tuple) else (int(r), None)
            label = f"{reason}: frame {t}" if j is None else f"{reason}: {t} to {j}"
            yield f"rejects/{_safe(reason)}/{src}/{n}/{i}", reason, label, t, j


def _bars(hist: Histogram):
    """A manifest histogram as BarChart arguments: the bins up to the last non-empty one; the
    open-ended last bin (edge 1e9) drawn as wide as the one before it."""
    counts = list(hist.counts)
    while counts and counts[-1] == 0:
        counts.pop()
    edges = hist.edges[: len(counts) + 1]
    widths = [b - a for a, b in zip(edges, edges[1:])]
    if len(widths) > 1 and edges[-1] >= 1e9:
        widths[-1] = widths[-2]
    return counts, edges[: len(counts)], widths


def log_manifest(rec, manifest: Manifest, root: Path) -> None:
    import rerun as rr

    rec.log("dataset/manifest", rr.TextDocument(summarize(manifest, root), media_type="text/plain"), static=True)
    for i, s in enumerate(manifest.sources):
        color = _COLORS[i % len(_COLORS)]
        for name, hist in (("k_seconds", s.k_seconds_hist), ("episode_seconds", s.duration_hist)):
            if hist is None:
                continue
            counts, left, widths = _bars(hist)
            if counts:
                # x = each bin's centre (seconds), as wide as the bin.
                centers = [a + w / 2 for a, w in zip(left, widths)]
                rec.log(f"dataset/hist/{_safe(s.name)}/{name}",
                        rr.BarChart(counts, abscissa=centers, widths=widths, color=color), static=True)


def log_episode(rec, n: int, ep: StoredEpisode, pair_counter: int, preview=None) -> int:
    """Log one episode and its pairs; returns the number of pairs."""
    import rerun as rr

    meta = ep.meta
    src = _safe(meta["source"])
    base, pbase = f"episodes/{src}/{n}", f"pairs/{src}/{n}"
    media = _MEDIA[meta["frame_format"]]
    ts, idx = meta["timestamps"], meta["source_indices"]
    rec.log(f"{base}/info", rr.TextDocument(_episode_text(meta, ep.shard), media_type="text/markdown"), static=True)
    depth = ep.per_frame.get("depth.png")
    latents = ep.per_frame.get("latent.npy") if preview is not None else None

    def depth_image(i: int):
        return rr.EncodedDepthImage(blob=depth[i], media_type="image/png", meter=65535.0)

    strip = episode_strip(ep.frames)
    # Static, so the strip shows on every timeline; what moves on it is the pair's span (pair,
    # time) and the cursor (time, frame).
    rec.log(f"{base}/strip", rr.EncodedImage(contents=strip.jpeg, media_type="image/jpeg"), static=True)
    if meta["pairs"]:
        rec.log(f"{base}/strip/anchors", rr.Points2D([(strip.x(t), strip.height - 4) for t, _ in meta["pairs"]],
                                                     radii=3.0, colors=_ANCHOR), static=True)
    for i, blob in enumerate(ep.frames):
        rec.set_time("frame", sequence=int(idx[i]))
        rec.set_time("time", duration=float(ts[i]))
        rec.log(f"{base}/frame", rr.EncodedImage(contents=blob, media_type=media))
        rec.log(f"{base}/strip/cursor", rr.LineStrips2D([[(strip.x(i), 0), (strip.x(i), strip.height)]],
                                                       radii=1.0, colors=_CURSOR))
        if depth is not None:
            rec.log(f"{base}/depth", depth_image(i))
        if latents is not None:  # decoded, unlike the frames: a latent is no image
            rec.log(f"{base}/latent_preview", rr.Image(preview(latents[i])))
    rec.reset_time()
    log_rejects(rec, n, ep)
    for p, (t, j) in enumerate(meta["pairs"]):
        rec.set_time("pair", sequence=pair_counter + p)
        # Also at the anchor's own time, so on `time` the k series marks every anchor of the
        # episode strip and the pair panes follow the episode as it plays.
        rec.set_time("frame", sequence=int(idx[t]))
        rec.set_time("time", duration=float(ts[t]))
        k_s = ts[j] - ts[t]
        k_f = idx[j] - idx[t]
        rec.log(f"{pbase}/frame_t", rr.EncodedImage(contents=ep.frames[t], media_type=media))
        rec.log(f"{pbase}/frame_tk", rr.EncodedImage(contents=ep.frames[j], media_type=media))
        if depth is not None:
            rec.log(f"{pbase}/depth_t", depth_image(t))
            rec.log(f"{pbase}/depth_tk", depth_image(j))
        rec.log(f"{pbase}/k_seconds", rr.Scalars(k_s))
        rec.log(f"{pbase}/k_frames", rr.Scalars(float(k_f)))
        rec.log(f"{pbase}/info", rr.TextDocument(pair_text(meta, t, j, p), media_type="text/markdown"))
        rec.log(f"{base}/strip/pair", rr.Boxes2D(mins=[(strip.x(t), 1)], sizes=[(strip.x(j) - strip.x(t), strip.height - 2)],
                                                 radii=1.5, colors=_SPAN, labels=[f"pair {p + 1}"]))
    rec.reset_time()
    return len(meta["pairs"])


def log_rejects(rec, n: int, ep: StoredEpisode) -> None:
    """The episode's stored rejects, each its own static entity: its image and its facts."""
    import rerun as rr

    for path, reason, _, t, j in stored_rejects(n, ep.meta):
        image = side_by_side(ep.frames[t], None if j is None else ep.frames[j])
        rec.log(f"{path}/image", rr.EncodedImage(contents=image, media_type="image/jpeg"), static=True)
        rec.log(f"{path}/info", rr.TextDocument(reject_text(ep.meta, t, j, reason), media_type="text/markdown"),
                static=True)


def reject_text(meta: dict, t: int, j: int | None, reason: str) -> str:
    ts, idx = meta["timestamps"], meta["source_indices"]
    if j is None:
        what = [("rejected", f"{reason}: frame {idx[t]} ({ts[t]:.3f} s) is never an anchor or a partner")]
        return _rows(what + _origin(meta))
    return _rows([("rejected", f"{reason}: this pair is never drawn"), *_origin(meta), *_span(meta, t, j)])


def _origin(meta: dict) -> list[tuple[str, str]]:
    return [("source", meta["source"]), ("embodiment", meta["embodiment"]), ("episode", meta["episode_id"]),
            ("camera", meta["camera"])]


def _span(meta: dict, t: int, j: int) -> list[tuple[str, str]]:
    ts, idx = meta["timestamps"], meta["source_indices"]
    return [("t", f"frame {idx[t]} ({ts[t]:.3f} s)"), ("t+k", f"frame {idx[j]} ({ts[j]:.3f} s)"),
            ("k", f"{idx[j] - idx[t]} frames, {ts[j] - ts[t]:.3f} s")]


def _rows(rows: list[tuple[str, object]]) -> str:
    return "\n".join(f"- **{k}**: {v}" for k, v in rows)


def _filtered(meta: dict) -> str | None:
    """What the filters rejected of this episode's candidate pairs, when it was built with them."""
    counts = (meta.get("filters") or {}).get("counts")
    if not counts:
        return None
    by = ", ".join(f"{r} {c}" for r, c in sorted(counts.get("pairs", {}).items()))
    total = counts.get("candidate_pairs", 0)
    return f"kept; {total - counts.get('kept_pairs', total)} of {total} candidate pairs rejected" + (f" ({by})" if by else "")


def pair_text(meta: dict, t: int, j: int, p: int) -> str:
    """The pair facts: where it comes from and how far apart its frames are."""
    ts, idx = meta["timestamps"], meta["source_indices"]
    filters = _filtered(meta)
    rows = [
        ("pair", f"{p + 1} of {len(meta['pairs'])} in this episode"),
        *([("filters", filters)] if filters else []),
        ("source", meta["source"]),
        ("embodiment", meta["embodiment"]),
        ("episode", meta["episode_id"]),
        ("camera", meta["camera"]),
        ("t", f"frame {idx[t]} ({ts[t]:.3f} s)"),
        ("t+k", f"frame {idx[j]} ({ts[j]:.3f} s)"),
        ("k", f"{idx[j] - idx[t]} frames, {ts[j] - ts[t]:.3f} s"),
        ("language", meta.get("language") or ""),
    ]
    return "\n".join(f"- **{k}**: {v}" for k, v in rows)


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
           spawn: bool = False, serve: bool = False, source: str | None = None,
           episode: str | None = None, latents_preview: bool = False,
           while_served: Callable[[dict], None] | None = None) -> dict:
    """Log ``dataset`` (narrowed by ``source`` / ``episode``, at most ``limit`` episodes) to the
    chosen sinks, with the pair blueprint. Returns {episodes, pairs[, url]}.

    With ``serve``, ``while_served(counts)`` runs while the gRPC server is up (the CLI waits for
    Ctrl-C in it); the recording is closed when it returns. Every call closes its own recording
    and its threads before returning, so in-process calls (the tests, a notebook) leave nothing behind."""
    import rerun as rr

    manifest, root = load_manifest(dataset)
    chosen = select_episodes(manifest, root, source=source, episode=episode, limit=limit)
    first = next(chosen, None)
    if first is None and (source or episode):
        what = " ".join(x for x in (f"--source {source}" if source else "", f"--episode {episode}" if episode else "") if x)
        raise UniskillError(f"{what}: no such episode in {root}")

    preview = None
    if latents_preview:
        from uniskill_data.stages.latents import latent_previewer

        preview = latent_previewer(manifest)
    # A recording of our own, never the global one: it is closed below, whatever happens.
    rec = rr.RecordingStream("uniskill-data", recording_id=str(Path(dataset).resolve()))
    try:
        counts = _log_all(rec, manifest, root, first, chosen, save=save, spawn=spawn, serve=serve, preview=preview)
        if serve and while_served is not None:
            while_served(counts)
    finally:
        _close(rec)
        del rec
        _release_closed_recordings()
    return counts


def _log_all(rec, manifest: Manifest, root: Path, first, chosen, *, save, spawn: bool, serve: bool, preview=None) -> dict:
    import rerun as rr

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
    # Sent first, so a live viewer lays the data out as it arrives; it goes to every sink.
    _send_blueprint(rec, build_blueprint(_selection(*first) if first else None, [_safe(s.name) for s in manifest.sources]))
    log_manifest(rec, manifest, root)
    episodes = pairs = 0
    for n, ep in itertools.chain([first] if first else [], chosen):
        pairs += log_episode(rec, n, ep, pairs, preview)
        episodes += 1
    counts.update(episodes=episodes, pairs=pairs)
    rec.flush()
    return counts


def _send_blueprint(rec, blueprint) -> None:
    """``rec.send_blueprint(blueprint)``, less its leak: rerun 0.41 builds the blueprint in a
    stream of its own with an in-memory sink that refers back to that stream, and never closes it,
    so each call left 2 threads running for good. The same steps as rerun's
    ``create_in_memory_blueprint``, with the stream closed once its contents are sent."""
    import rerun as rr
    from rerun import bindings

    stream = rr.RecordingStream._from_native(bindings.new_blueprint(
        application_id=rec.get_application_id(), make_default=False, make_thread_default=False, default_enabled=True))
    try:
        stream.set_time("blueprint", sequence=0)
        blueprint.to_blueprint()._log_to_stream(stream)
        memory = stream.memory_recording()
        bindings.send_blueprint(memory.storage, True, True, recording=rec.to_native())  # make_active, make_default
    finally:
        stream.disconnect()


def _close(rec) -> None:
    """Flush every sink (the .rrd is complete after this), then close them all."""
    try:
        rec.flush()
    finally:
        rec.disconnect()


def _release_closed_recordings() -> None:
    """End the threads of recordings no Python object refers to any more.

    A dropped ``RecordingStream`` is only moved to the SDK's list of orphaned recordings, which
    keeps its ``RecordingStream`` and ``ChunkBatcher`` threads alive until the next ``rr.init``
    (2 threads per recording, 4 per ``inspect`` call in rerun 0.41): a test suite that calls
    ``inspect`` in-process piled them up. This is the call ``rr.init`` makes for that cleanup."""
    from rerun import bindings

    bindings.flush_and_cleanup_orphaned_recordings()
