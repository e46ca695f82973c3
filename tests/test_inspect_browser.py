"""The inspect layout in a real browser: `rerun --web-viewer` serves the recording on localhost,
Debian's chromium (through playwright, WebGL on SwiftShader) opens it, and the screenshot must
show the pair row: the stored frames of a pair, frame_t left of frame_tk, found in the pixels by
template matching against the shard's own JPEGs. The console may hold no error but the
GPU-adapter fallback. UNISKILL_UPDATE_SCREENSHOT=1 also writes docs/inspect_blueprint.png."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO
from tests.test_inspect_blueprint import two_sources  # noqa: F401 - the fixture, shared
from uniskill_data.cli import main

CHROMIUM = Path("/usr/bin/chromium")
LOCAL = ("127.0.0.1", "localhost")
DEADLINE_S = 240  # the viewer under SwiftShader on a loaded 2-core machine; about 40 s unloaded
# The only console errors allowed: the viewer finding no WebGPU adapter and falling back to WebGL.
GPU_FALLBACK = ("adapter", "webgpu")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_listening(port: int, proc: subprocess.Popen, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if proc.poll() is not None:
            pytest.fail(f"rerun --web-viewer exited with {proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            time.sleep(0.2)
    pytest.fail(f"rerun --web-viewer did not listen on 127.0.0.1:{port} within {seconds} s")


def _find(screen: np.ndarray, frame: np.ndarray) -> tuple[float, int, int, int]:
    """Best normalised correlation of ``frame`` in ``screen`` over display sizes: (score, x, y, size)."""
    import cv2

    best = (-1.0, 0, 0, 0)
    for size in range(48, min(screen.shape[:2]), 4):
        tpl = cv2.resize(frame, (size, size), interpolation=cv2.INTER_LINEAR)
        res = cv2.matchTemplate(screen, tpl, cv2.TM_CCOEFF_NORMED)
        _, score, _, (x, y) = cv2.minMaxLoc(res)
        if score > best[0]:
            best = (float(score), x, y, size)
    return best


def _pair_row_shown(png: bytes, pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[bool, str]:
    """Whether some pair's frame_t and frame_tk are both on screen, side by side, t on the left."""
    import cv2

    screen = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    top = screen[: screen.shape[0] // 2]  # the pair row is the upper half of the layout
    seen = []
    for ft, ftk in pairs:
        st, xt, yt, nt = _find(top, ft)
        sk, xk, yk, nk = _find(top, ftk)
        seen.append(f"t {st:.2f}@{xt},{yt} tk {sk:.2f}@{xk},{yk}")
        if st > 0.9 and sk > 0.9 and xt + nt <= xk and abs(yt - yk) < 0.2 * nt:
            return True, seen[-1]
    return False, "; ".join(seen)


@pytest.mark.timeout(420)
@pytest.mark.skipif(
    os.environ.get("UNISKILL_BROWSER_TESTS") != "1",
    reason="real-browser test: run `make test-browser` (UNISKILL_BROWSER_TESTS=1). Inside the full suite it hung "
    "twice on the 2-core machine (the viewer and playwright's driver at 100% CPU, no chromium left), so it runs "
    "in a fresh pytest process of its own until that is understood",
)
def test_web_viewer_shows_the_pair_row(two_sources, tmp_path):  # noqa: F811
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: `make test` installs Debian's chromium (scripts/bootstrap.sh)")
    import cv2
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard

    rrd = tmp_path / "view.rrd"
    assert main(["inspect", str(two_sources), "--save", str(rrd)]) == 0
    m, root = load_manifest(two_sources)
    first = next(iter_shard(root / m.shards[0].path))  # the episode the pair views follow

    def gray(blob: bytes) -> np.ndarray:
        return cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_GRAYSCALE)

    pairs = [(gray(first.frames[t]), gray(first.frames[j])) for t, j in first.meta["pairs"]]

    web, grpc = _port(), _port()
    exe = Path(shutil.which("rerun", path=str(REPO / ".venv" / "bin")) or "rerun")
    env = dict(os.environ, BROWSER="true", RERUN_ANALYTICS="false")  # it must not open a browser itself
    cmd = [str(exe), str(rrd), "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(web), "--port", str(grpc)]
    log = (tmp_path / "rerun.log").open("w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    shots, browser = tmp_path / "shots0", None
    shown, why, png = False, "no screenshot taken", b""
    try:
        _wait_listening(web, proc, 30)
        url = f"http://127.0.0.1:{web}/?renderer=webgl&url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        # The browser runs in a process of its own (tests/browser_shots.py), polled here through
        # the screenshots it writes: a hung browser can then only fail this test, never hang it.
        for attempt in range(2):  # a browser that died before its first screenshot gets one retry
            shots = tmp_path / f"shots{attempt}"
            shots.mkdir()
            blog = (tmp_path / f"browser{attempt}.log").open("w")
            browser = subprocess.Popen(
                [sys.executable, "-m", "tests.browser_shots", url, str(shots), str(DEADLINE_S)],
                cwd=REPO, stdout=blog, stderr=subprocess.STDOUT, start_new_session=True,
            )
            end, seen = time.monotonic() + DEADLINE_S + 60, 0
            while not shown and time.monotonic() < end:
                files = sorted(shots.glob("shot-*.png"))
                for f in files[seen:]:
                    png = f.read_bytes()
                    shown, why = _pair_row_shown(png, pairs)
                    if shown:
                        break
                seen = len(files)
                if shown:
                    break
                if browser.poll() is not None and seen == len(sorted(shots.glob("shot-*.png"))):
                    why += f"; the browser process exited with {browser.returncode} (see {blog.name})"
                    break
                if seen == 0 and time.monotonic() > end - DEADLINE_S:  # no screenshot in 60 s: hung at start
                    why = f"no screenshot within 60 s (see {blog.name})"
                    break
                time.sleep(1)
            (shots / "stop").touch()
            try:
                browser.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(browser.pid, signal.SIGKILL)
                browser.wait(10)
            blog.close()
            if shown or seen > 0:
                break
        if png:
            (tmp_path / "inspect_blueprint.png").write_bytes(png)
    finally:
        for p in (browser, proc):  # the browser (and its driver), the rerun wrapper and its viewer binary
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            if p is not None:
                p.wait(10)
        log.close()
    errors = [json.loads(line) for line in (shots / "errors.jsonl").read_text().splitlines()] if (shots / "errors.jsonl").exists() else []
    external = [json.loads(line) for line in (shots / "external.jsonl").read_text().splitlines()] if (shots / "external.jsonl").exists() else []
    if os.environ.get("UNISKILL_UPDATE_SCREENSHOT") == "1" and shown:
        (REPO / "docs" / "inspect_blueprint.png").write_bytes(png)
    assert shown, f"the pair row never showed a stored pair within {DEADLINE_S} s ({why}); see {tmp_path}"
    unexpected = [e for e in errors if not any(w in e.lower() for w in GPU_FALLBACK)]
    assert not unexpected, unexpected
    # What the page asked of the internet (web font, rerun's telemetry, version and examples
    # checks) was answered empty by local_only: nothing left the machine.
    assert all(u.split("/")[2].split(":")[0] not in LOCAL for u in external)
