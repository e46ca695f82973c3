"""The data model every source produces and every stage consumes."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uniskill_data.errors import SourceError

# Frames are RGB uint8 arrays of shape (H, W, 3), in presentation order.
FrameIter = Iterator[np.ndarray]
# The size a consumer will resize each frame to: displayed (h, w) -> (h, w). A decoder that can
# scale on the way out (libswscale) is handed it, so no full-resolution RGB frame is made.
SizePlan = Callable[[int, int], tuple[int, int]]


@dataclass
class Episode:
    """One continuous recording from one camera.

    ``timestamps`` are seconds from the first frame, one per frame, as the container or log
    recorded them (never re-derived from a nominal rate), so 30000/1001 fps and variable frame
    rate come out right. ``fps`` is the nominal rate: the source's declared rate, or the median
    of the timestamp deltas when the format declares none.

    ``frames`` is a zero-argument callable returning a fresh iterator over the frames, read
    lazily and in order in a single sequential pass; it must yield exactly ``num_frames`` frames.
    ``source_indices`` maps stored frame i to its index in the stream as recorded (identity by
    default), so a source that drops frames still reports true source indices.

    ``scaled_frames``, when a source sets it, is ``frames`` with a ``SizePlan``: the decoder
    scales every frame to the plan's size itself (cheaper and sharper than resizing full-size
    RGB afterwards). Consumers ask for it through ``iter_frames(resize_to=...)``.

    ``depth``, when a source has depth of its own (a simulator's z-buffer, a depth camera), is
    like ``frames``: a fresh iterator of float32 (H, W) metric depth in metres, one map per frame,
    aligned with the frames; 0, NaN or inf mark pixels without a value.
    """

    id: str
    source: str
    embodiment: str
    camera: str
    fps: float
    timestamps: np.ndarray
    frames: Callable[[], FrameIter]
    path: str = ""
    language: str | None = None
    actions: np.ndarray | None = None
    state: np.ndarray | None = None
    source_indices: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    scaled_frames: Callable[[SizePlan], FrameIter] | None = None
    depth: Callable[[], Iterator[np.ndarray]] | None = None

    def __post_init__(self) -> None:
        ts = check_timestamps(self.timestamps, path=self.path, episode=self.id)
        self.timestamps = ts
        if self.source_indices is None:
            self.source_indices = np.arange(len(ts), dtype=np.int64)
        else:
            self.source_indices = np.asarray(self.source_indices, dtype=np.int64)
            if self.source_indices.shape != ts.shape:
                raise SourceError(
                    f"source_indices has {len(self.source_indices)} entries for {len(ts)} timestamps",
                    path=self.path,
                    episode=self.id,
                )
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise SourceError(f"fps must be positive, got {self.fps}", path=self.path, episode=self.id)
        for name in ("actions", "state"):
            arr = getattr(self, name)
            if arr is not None and len(arr) != len(ts):
                raise SourceError(
                    f"{name} has {len(arr)} rows but the episode has {len(ts)} frames",
                    path=self.path,
                    episode=self.id,
                )

    @property
    def num_frames(self) -> int:
        return len(self.timestamps)

    @property
    def duration(self) -> float:
        return float(self.timestamps[-1] - self.timestamps[0]) if self.num_frames else 0.0

    def iter_frames(self, resize_to: SizePlan | None = None) -> FrameIter:
        """Frames in order; raises SourceError if the source yields a different count. With
        ``resize_to``, a source that can scale in its decoder yields frames of that size; the
        others yield them as stored, so the caller still resizes whatever does not match."""
        n = 0
        frames = self.scaled_frames(resize_to) if resize_to is not None and self.scaled_frames else self.frames()
        for frame in frames:
            if n >= self.num_frames:
                raise SourceError(
                    f"decoder yielded more frames than the {self.num_frames} timestamps",
                    path=self.path,
                    episode=self.id,
                )
            yield frame
            n += 1
        if n != self.num_frames:
            raise SourceError(
                f"decoded {n} frames but the container lists {self.num_frames} (truncated or corrupt?)",
                path=self.path,
                episode=self.id,
            )


def check_timestamps(timestamps, *, path: str, episode: str) -> np.ndarray:
    """``timestamps`` as float64 seconds, or a SourceError naming the file, the episode and the
    first bad frame: not numbers, not 1-D, no frames at all, not finite (NaN, inf), or not
    strictly increasing (a repeat or a step back).

    "Increasing" is in presentation order, the order frames are stored and yielded. Containers
    with B-frames store packets in decode order, where pts go down; the video reader sorts them
    into presentation order first (``video.probe_timestamps``), so only a repeated pts, two
    frames shown at the same instant, fails there. Logs (ROS bags, parquet, HDF5, pickles) record
    frames in presentation order already, so a step back is refused as it stands, never re-sorted:
    re-sorting would reorder frames against their pixels."""
    try:
        ts = np.asarray(timestamps, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SourceError(f"timestamps are not numbers: {exc}", path=path, episode=episode) from None
    if ts.ndim != 1:
        raise SourceError(f"timestamps must be 1-D, got shape {ts.shape}", path=path, episode=episode)
    if not len(ts):
        raise SourceError("the episode has no frames (zero timestamps)", path=path, episode=episode)
    finite = np.isfinite(ts)
    if not finite.all():
        bad = int(np.argmin(finite))
        raise SourceError(f"timestamp of frame {bad} is {ts[bad]} (not finite)", path=path, episode=episode)
    steps = np.diff(ts)
    if not np.all(steps > 0):
        bad = int(np.argmax(steps <= 0))
        how = "repeats" if steps[bad] == 0 else "goes back"
        raise SourceError(
            f"timestamps are not strictly increasing: frame {bad + 1} {how} "
            f"({ts[bad]:.6f} s then {ts[bad + 1]:.6f} s)",
            path=path,
            episode=episode,
        )
    return ts


def fps_from_timestamps(ts: np.ndarray) -> float:
    """Nominal rate from timestamps: 1 / median frame interval (robust to a held last frame)."""
    ts = np.asarray(ts, dtype=np.float64)
    if len(ts) < 2:
        return 1.0
    return float(1.0 / np.median(np.diff(ts)))
