"""``filters.write_rejects``: the build's ``rejects/`` folder, beside the shards, never in them.

The workers make a few thumbnails per reason and episode (``stages.filters.rejects``); the
build's main process keeps the first ``PER_REASON`` of each (source, reason) in build order, so
the folder is the same at any worker count, and journals the index so that a resume continues
it. Files: ``rejects/<source>/<reason>/<episode key>-<frame>[-<frame>].jpg``; the index (also
``report.rejects`` in the manifest) lists each with its episode id and frames."""

from __future__ import annotations

import json
import re
from pathlib import Path

REJECTS = "rejects"
INDEX = f"{REJECTS}/index.json"
PER_REASON = 8  # thumbnails kept per source and reason
_OURS = re.compile(r"e\d{8}(s\d{3})?-\d+(-\d+)?\.jpg")  # <episode key>-<t>[-<j>].jpg


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "_"


class RejectStore:
    def __init__(self, out: Path, enabled: bool, state: dict | None = None):
        self.out, self.enabled = Path(out), enabled
        self.index: dict[str, dict[str, list[dict]]] = json.loads(json.dumps(state)) if state else {}

    def add(self, source: str, key: str, episode: str, thumbs: list[dict] | None) -> None:
        """Record an episode's thumbnails (kept or skipped), in build order."""
        if not self.enabled or not thumbs:
            return
        for th in thumbs:
            entries = self.index.setdefault(source, {}).setdefault(th["reason"], [])
            if len(entries) >= PER_REASON:
                continue
            rel = f"{REJECTS}/{_safe(source)}/{_safe(th['reason'])}/{key}-{'-'.join(map(str, th['frames']))}.jpg"
            path = self.out / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(th["jpg"])
            entries.append({"file": rel, "episode": episode, "frames": list(th["frames"])})

    def state(self) -> dict:
        return self.index

    def finish(self) -> dict | None:
        """Write the index; drop files a killed run wrote past its journal. None when disabled."""
        if not self.enabled:
            return None
        listed = {e["file"] for by in self.index.values() for es in by.values() for e in es}
        root = self.out / REJECTS
        if root.is_dir():
            for p in sorted(root.glob("*/*/*.jpg")):
                # Only names a build of ours writes: a foreign file there is never deleted.
                if _OURS.fullmatch(p.name) and p.relative_to(self.out).as_posix() not in listed:
                    p.unlink()
        root.mkdir(exist_ok=True)
        (self.out / INDEX).write_text(json.dumps(self.index, indent=1, sort_keys=True) + "\n")
        return self.index


def discard(out: Path) -> None:
    """``--overwrite``: remove a previous build's rejects, only the names a build of ours writes
    (and folders that are then empty)."""
    root = Path(out) / REJECTS
    if not root.is_dir():
        return
    for p in root.glob("*/*/*.jpg"):
        if _OURS.fullmatch(p.name):
            p.unlink()
    (root / "index.json").unlink(missing_ok=True)
    for d in sorted((d for d in root.rglob("*") if d.is_dir()), key=lambda d: -len(d.parts)) + [root]:
        if not any(d.iterdir()):
            d.rmdir()
