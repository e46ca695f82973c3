"""The inspect layout in a real browser: `rerun --web-viewer` serves the recording on localhost,
Debian's chromium (through playwright, WebGL on SwiftShader) opens it, and the screenshot must
show the pair row: the stored frames of a pair, frame_t left of frame_tk, found in the pixels by
template matching against the shard's own JPEGs. The console may hold no error but the
GPU-adapter fallback. UNISKILL_UPDATE_SCREENSHOT=1 also writes docs/inspect_blueprint.png.

The viewer, playwright's driver and chromium all run under tests/browser_shots.py, in a process
tree of its own that tests/browser_watchdog.py kills whole at a wall-clock deadline (a process
that only sleeps and kills, so the deadline holds even if this one is starved or stuck), and
that this test polls and kills at its own deadline too: whatever hangs there fails this test
with a message, and never hangs the suite."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from tests.browser_watchdog import kill_marked, marked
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
    # Two deadlines: the watchdog's (a process that only sleeps and kills, so it holds whatever
    # state this process is in) and, a little later, this test's own.
    start = time.monotonic()
    end = start + DEADLINE_S + 30
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.browser_watchdog", token, str(DEADLINE_S),
         sys.executable, "-m", "tests.browser_shots", str(rrd), str(shots), str(DEADLINE_S)],
        cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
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
        leftover = kill_marked(token, proc)
        proc.wait(10)
        log.close()
    assert not marked(token), "processes of the browser run survived SIGKILL"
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
def test_the_watchdog_kills_a_hung_run_whole_even_what_left_its_process_group(tmp_path):
    """What the deadline does to a hung run, with nobody else acting: the watchdog's child
    started a grandchild in a session of its own (as playwright starts chromium), both sleep
    forever; after the watchdog's 3 s both are gone and it exits with 124."""
    token = uuid.uuid4().hex
    script = ("import subprocess, sys, time; "
              "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'], start_new_session=True); "
              "time.sleep(600)")
    watchdog = subprocess.Popen([sys.executable, "-m", "tests.browser_watchdog", token, "3", sys.executable, "-c", script],
                                cwd=REPO, start_new_session=True)
    deadline = time.monotonic() + 20
    while len(marked(token)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    pids = marked(token)
    assert len(pids) == 2 and watchdog.pid not in pids
    assert len({os.getpgid(p) for p in pids}) == 2, "the grandchild left the child's group: a killpg alone misses it"
    try:
        assert watchdog.wait(30) == 124
        assert not marked(token), marked(token)
    finally:
        kill_marked(token, watchdog)


@pytest.mark.timeout(60)
def test_the_run_starts_with_normal_scheduling_after_an_av1_encode(tmp_path):
    """The cause of the hang: lerobot's AV1 encoder (libsvtav1 through PyAV) leaves the calling
    thread SCHED_FIFO as root, and the browser run inherited it. The watchdog starts the run
    SCHED_OTHER whatever this process's policy is."""
    import av

    from tests.browser_watchdog import normal_scheduling

    with av.open(str(tmp_path / "a.mp4"), "w") as out:
        s = out.add_stream("libsvtav1", rate=10, options={"preset": "12", "svtav1-params": "log-level=0"})
        s.width, s.height, s.pix_fmt = 64, 64, "yuv420p"
        for i in range(3):
            f = av.VideoFrame.from_ndarray(np.zeros((64, 64, 3), np.uint8), format="rgb24")
            f.pts = i
            for p in s.encode(f):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
    try:
        code = "import os; print(os.sched_getscheduler(0))"
        child = subprocess.run([sys.executable, "-m", "tests.browser_watchdog", uuid.uuid4().hex, "30",
                                sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=50)
        assert child.stdout.strip() == str(os.SCHED_OTHER), (fifo, child.stdout, child.stderr[-500:])
    finally:
        normal_scheduling()
    if not fifo:
        pytest.skip("this libsvtav1 (or a non-root user) left the scheduling alone: the run was not at risk")
