"""Shared fixtures for the spine tests: small videos whose frames encode their own index."""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import pytest

from tests.fixtures.videos import write_video

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _normal_scheduling():
    """libsvtav1 (PyAV's AV1 encoder, lerobot's default) switches the calling thread to
    SCHED_FIFO when run as root; every process the suite started afterwards inherited it, and two
    spinning real-time children on 2 cores starved the machine, the test's own deadlines included
    (the browser test's hang). Each test gets the normal policy back."""
    yield
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_file(rel: str) -> Path:
    path = SHARED_DATA / rel
    if not path.exists():
        pytest.skip(f"real sample {path} is not on this machine (see ../shared/data/README.md)")
    return path


@pytest.fixture(scope="session")
def video_dir(tmp_path_factory) -> dict:
    """Four good clips (NTSC 29.97, VFR, 12 fps webm-like, 15 fps) and three bad files."""
    root = tmp_path_factory.mktemp("videos")
    truth = {}
    truth["ntsc.mp4"] = write_video(root / "ntsc.mp4", 100, fps=Fraction(30000, 1001))
    vfr_times = []
    t = 0.0
    for i in range(80):  # intervals alternate 20 ms / 60 ms with a 150 ms hiccup every 10 frames
        vfr_times.append(t)
        t += 0.15 if i % 10 == 9 else (0.02 if i % 2 else 0.06)
    truth["nested/vfr.mp4"] = write_video(root / "nested" / "vfr.mp4", 80, times=vfr_times)
    truth["nested/deeper/slow.mkv"] = write_video(root / "nested" / "deeper" / "slow.mkv", 36, fps=12)
    truth["robot.mov"] = write_video(root / "robot.mov", 45, fps=15, size=(120, 90))
    good = dict(truth)
    # Bad inputs: not a video, empty, and an mp4 cut in half.
    (root / "bad").mkdir()
    (root / "bad" / "notavideo.mp4").write_bytes(b"hello, I am a text file" * 10)
    (root / "bad" / "empty.webm").write_bytes(b"")
    full = (root / "ntsc.mp4").read_bytes()
    (root / "bad" / "truncated.mp4").write_bytes(full[: len(full) // 2])
    # A WebM cut short still opens and decodes, just with fewer frames: caught by its duration.
    write_video(root / "whole.webm", 60, fps=12, codec="libvpx-vp9")
    whole = (root / "whole.webm").read_bytes()
    (root / "bad" / "cut.webm").write_bytes(whole[: len(whole) * 6 // 10])
    (root / "whole.webm").unlink()
    (root / "notes.txt").write_text("not picked up: wrong extension")
    bad = ["bad/cut.webm", "bad/empty.webm", "bad/notavideo.mp4", "bad/truncated.mp4"]
    return {"root": root, "truth": good, "bad": bad}


def pipeline_dict(root: Path, **sections) -> dict:
    data = {"sources": [{"kind": "video_folder", "path": str(root), "embodiment": "human"}]}
    data.update(sections)
    return data
