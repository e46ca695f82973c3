"""The inspect layout in a real browser: `rerun --web-viewer` serves the recording on localhost,
Debian's chromium (through playwright, WebGL on SwiftShader) opens it, and the screenshot must
show the pair row: the stored frames of a pair, frame_t left of frame_tk, found in the pixels by
template matching against the shard's own JPEGs. The console may hold no error but the
GPU-adapter fallback. UNISKILL_UPDATE_SCREENSHOT=1 also writes docs/inspect_blueprint.png.

The viewer, playwright's driver and chromium all run under tests/browser_shots.py, in a process
tree of its own that this test polls and kills at a wall-clock deadline: whatever hangs there
fails this test with a message, and never hangs the suite."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO
from tests.test_inspect_blueprint import two_sources  # noqa: F401 - the fixture, shared
from uniskill_data.cli import main

CHROMIUM = Path("/usr/bin/chromium")
LOCAL = ("127.0.0.1", "localhost")
# The whole browser run, killed at it. Seen: ~40 s unloaded; 160-260 s with six engineers'
# builds and tests on the 2 cores (load 12-19), most of it the viewer taking in the recording.
DEADLINE_S = 300
# The only console errors allowed: the viewer finding no WebGPU adapter and falling back to WebGL.
GPU_FALLBACK = ("adapter", "webgpu")


def _screen(png: bytes):
    """The screenshot in grey at half its size: the searches below cost a quarter (they compete
    with the browser for the CPU), and a 64-px frame shown at ~200 px is still plain to see."""
    import cv2

    screen = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    return cv2.resize(screen, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)


def _find(screen: np.ndarray, frame: np.ndarray) -> tuple[float, int, int, int]:
    """Best normalised correlation of ``frame`` in ``screen`` over display sizes: (score, x, y, size)."""
    import cv2

    best = (-1.0, 0, 0, 0)
    for size in range(24, min(screen.shape[:2]), 2):
        tpl = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
        res = cv2.matchTemplate(screen, tpl, cv2.TM_CCOEFF_NORMED)
        _, score, _, (x, y) = cv2.minMaxLoc(res)
        if score > best[0]:
            best = (float(score), x, y, size)
    return best


def _strip_shown(png: bytes, strip: np.ndarray) -> float:
    """How well the episode strip (as the recording holds it) is found in the lower half of the
    screen, at any display width: the best normalised correlation, 0..1."""
    import cv2

    screen = _screen(png)
    low = screen[screen.shape[0] // 3 :]
    h, w = strip.shape
    best = -1.0
    for width in range(48, min(low.shape[1], w * 3), 4):
        height = round(h * width / w)
        if height < 6 or height >= low.shape[0]:
            continue
        tpl = cv2.resize(strip, (width, height), interpolation=cv2.INTER_AREA)
        best = max(best, float(cv2.minMaxLoc(cv2.matchTemplate(low, tpl, cv2.TM_CCOEFF_NORMED))[1]))
    return best


def _pair_row_shown(png: bytes, pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[bool, str]:
    """Whether some pair's frame_t and frame_tk are both on screen, side by side, t on the left."""
    screen = _screen(png)
    top = screen[: screen.shape[0] // 2]  # the pair row is the upper half of the layout
    seen = []
    for ft, ftk in pairs:
        st, xt, yt, nt = _find(top, ft)
        if st <= 0.9:  # not this pair: spare the second search (it competes with the browser for CPU)
            seen.append(f"t {st:.2f}@{xt},{yt}")
            continue
        sk, xk, yk, nk = _find(top, ftk)
        seen.append(f"t {st:.2f}@{xt},{yt} tk {sk:.2f}@{xk},{yk}")
        if st > 0.9 and sk > 0.9 and xt + nt <= xk and abs(yt - yk) < 0.2 * nt:
            return True, seen[-1]
    return False, "; ".join(seen)


MARK = "UNISKILL_BROWSER_RUN"  # in the environment of every process of one run, the browser's too


def _marked(token: str) -> list[int]:
    """The pids whose environment carries ``MARK=token``: everything the run started, even what
    left its process group (playwright puts chromium in one of its own) or was orphaned."""
    needle = f"{MARK}={token}".encode()
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != os.getpid():
            try:
                if needle in open(f"/proc/{d}/environ", "rb").read().split(b"\0"):
                    pids.append(int(d))
            except OSError:  # gone, or not ours to read
                pass
    return pids


def _kill_run(proc: subprocess.Popen, token: str) -> list[int]:
    """SIGKILL the run's process group and every marked process, until none is left; returns
    the pids that were still alive."""
    left = []
    for _ in range(20):
        pids = _marked(token)
        if proc.poll() is None:
            pids.append(proc.pid)
        if not pids:
            break
        left += [p for p in pids if p not in left]
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        time.sleep(0.1)
        proc.poll()  # reap it, so that it leaves /proc
    proc.wait(10)
    return left


def _strip_rows(rrd: Path) -> list[tuple[str, bytes]]:
    from rerun.chunk import RrdReader

    return [(c.entity_path, bytes(c.to_record_batch().column("EncodedImage:blob").to_pylist()[0][0]))
            for c in RrdReader(rrd).stream() if c.entity_path.endswith("/strip")]


def _lines(path: Path) -> list[str]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


@pytest.mark.timeout(DEADLINE_S + 120)
def test_web_viewer_shows_the_pair_row(two_sources, tmp_path):  # noqa: F811
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: `make test` installs Debian's chromium (scripts/bootstrap.sh)")
    import cv2
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard

    rrd = tmp_path / "view.rrd"
    m, root = load_manifest(two_sources)
    first = next(iter_shard(root / m.shards[0].path))  # the episode the pair views follow
    # Only its source: half the data for the viewer to take in, the same layout and pair views.
    assert main(["inspect", str(two_sources), "--save", str(rrd), "--source", first.meta["source"]]) == 0

    def gray(blob: bytes) -> np.ndarray:
        return cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_GRAYSCALE)

    pairs = [(gray(first.frames[t]), gray(first.frames[j])) for t, j in first.meta["pairs"]]
    src = first.meta["source"]
    (strip_row,) = [r for r in _strip_rows(rrd) if r[0] == f"/episodes/{src}/0/strip"]
    strip = gray(strip_row[1])
    shots, token = tmp_path / "shots", uuid.uuid4().hex
    shots.mkdir()
    log = (tmp_path / "browser.log").open("w")
    # The deadline is the parent's: the run is killed at it, whatever state it is in.
    start = time.monotonic()
    end = start + DEADLINE_S
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.browser_shots", str(rrd), str(shots), str(DEADLINE_S)],
        cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=dict(os.environ, **{MARK: token}),
    )
    shown, why, png, seen = False, "no screenshot taken", b"", 0
    try:
        while not shown and time.monotonic() < end:
            files = sorted(shots.glob("shot-*.png"))
            for f in files[seen:]:
                png = f.read_bytes()
                shown, why = _pair_row_shown(png, pairs)
                if shown:
                    break
            seen = len(files)
            if shown or proc.poll() is not None:
                break
            time.sleep(0.5)
        (shots / "stop").touch()
        elapsed = time.monotonic() - start
        try:
            proc.wait(min(20, max(1, end + 10 - time.monotonic())))
        except subprocess.TimeoutExpired:
            pass
    finally:
        leftover = _kill_run(proc, token)
        log.close()
    assert not _marked(token), "processes of the browser run survived SIGKILL"
    if png:
        (tmp_path / "inspect_blueprint.png").write_bytes(png)
    progress = _lines(shots / "progress.jsonl")
    state = (f"after {elapsed:.0f} s: {', '.join(progress) or 'the viewer never listened'}; {seen} screenshots; "
             f"exit code {proc.returncode}; killed {len(leftover)} processes; see {log.name} and {shots}")
    assert shown, f"the pair row never showed a stored pair within {DEADLINE_S} s ({why}); {state}"
    # The episode strip is not blank on the `pair` timeline (it was: its frames were only on `time`).
    score = _strip_shown(png, strip)
    assert score > 0.7, f"the episode strip is not on screen (best match {score:.2f}); see {tmp_path}"
    if os.environ.get("UNISKILL_UPDATE_SCREENSHOT") == "1":
        (REPO / "docs" / "inspect_blueprint.png").write_bytes(png)
    errors = _lines(shots / "errors.jsonl")
    unexpected = [e for e in errors if not any(w in e.lower() for w in GPU_FALLBACK)]
    assert not unexpected, unexpected
    # What the page asked of the internet (web font, rerun's telemetry, version and examples
    # checks) was answered empty by local_only: nothing left the machine.
    assert all(u.split("/")[2].split(":")[0] not in LOCAL for u in _lines(shots / "external.jsonl"))


@pytest.mark.timeout(60)
def test_a_run_is_killed_whole_even_what_left_its_process_group(tmp_path):
    """What the deadline does to a hung run: a child that started a grandchild in a session of
    its own (as playwright starts chromium), both sleeping forever, are both gone afterwards."""
    token = uuid.uuid4().hex
    script = ("import subprocess, sys, time; "
              "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'], start_new_session=True); "
              "time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True, env=dict(os.environ, **{MARK: token}))
    deadline = time.monotonic() + 20
    while len(_marked(token)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    pids = _marked(token)
    assert len(pids) == 2 and proc.pid in pids
    grandchild = next(p for p in pids if p != proc.pid)
    assert os.getpgid(grandchild) != proc.pid  # out of the child's group: a killpg alone misses it
    assert set(_kill_run(proc, token)) == set(pids)
    assert not _marked(token) and proc.returncode == -signal.SIGKILL
