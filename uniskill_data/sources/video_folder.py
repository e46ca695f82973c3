"""``video_folder``: every video file under a directory, one episode per file.

Timestamps come from the container's presentation timestamps (a demux pass, no decoding), so
30000/1001 fps, variable frame rate and held frames are exact. The embodiment is whatever the
pipeline says; the camera is ``default``; the episode id is the path relative to the root.
"""

from __future__ import annotations

from collections.abc import Iterator

from pydantic import Field

from uniskill_data.episode import Episode
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions
from uniskill_data.video import video_episode

VIDEO_EXTENSIONS = (".mp4", ".webm", ".mkv", ".avi", ".mov")


class VideoFolderOptions(SourceOptions):
    kind: str = "video_folder"
    extensions: list[str] = Field(default=list(VIDEO_EXTENSIONS), description="File suffixes to pick up.")
    glob: str = Field(default="**/*", description="Only files matching this pattern (relative to path), e.g. '*human*'.")


class VideoFolderSource(Source):
    kind = "video_folder"
    Options = VideoFolderOptions

    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        root = self.root
        if root.is_file():
            yield self.ref(root.name, root)
            return
        if not root.is_dir():
            yield Skipped(str(root), "path does not exist")
            return
        exts = {e.lower() for e in self.options.extensions}
        files = sorted(p for p in root.glob(self.options.glob) if p.is_file() and p.suffix.lower() in exts)
        if not files:
            yield Skipped(str(root), f"no video files ({', '.join(sorted(exts))}) under this directory")
        for n, path in enumerate(files):
            if self.options.max_episodes and n >= self.options.max_episodes:
                break
            yield self.ref(path.relative_to(root).as_posix(), path)

    def open_episode(self, ref: EpisodeRef) -> Episode:
        return video_episode(ref.path, id=ref.key, source=self.label, embodiment=self.options.embodiment)


SOURCE = VideoFolderSource
