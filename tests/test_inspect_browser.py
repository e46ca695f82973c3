"""The inspect layout in a real browser: `rerun --web-viewer` serves the recording on localhost,
Debian's chromium (through playwright, WebGL on SwiftShader) opens it, and the screenshot must
show the pair row: the stored frames of a pair, frame_t left of frame_tk, found in the pixels by
template matching against the shard's own JPEGs. The console may hold no error but the
GPU-adapter fallback. UNISKILL_UPDATE_SCREENSHOT=1 also writes docs/inspect_blueprint.png."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO
from tests.test_inspect_blueprint import two_sources  # noqa: F401 - the fixture, shared
from uniskill_data.cli import main

CHROMIUM = Path("/usr/bin/chromium")
SWIFTSHADER = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
LOCAL = ("127.0.0.1", "localhost")
VIEWPORT = {"width": 1024, "height": 640}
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
def test_web_viewer_shows_the_pair_row(two_sources, tmp_path):  # noqa: F811
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: `make test` installs Debian's chromium (scripts/bootstrap.sh)")
    import cv2
    from playwright.sync_api import sync_playwright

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
    errors, external = [], []
    try:
        _wait_listening(web, proc, 30)
        url = f"http://127.0.0.1:{web}/?renderer=webgl&url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=SWIFTSHADER, timeout=30_000)
            page = browser.new_page(viewport=VIEWPORT)

            def local_only(route):
                # Only localhost: anything else (web font, telemetry) is answered empty, never fetched.
                if route.request.url.split("/")[2].split(":")[0] in LOCAL:
                    route.continue_()
                else:
                    external.append(route.request.url)
                    route.fulfill(status=200, body="", content_type="text/css")

            page.route("**/*", local_only)
            page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
            page.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
            page.goto(url, timeout=30_000)
            end, shown, why = time.monotonic() + DEADLINE_S, False, "no screenshot taken"
            while not shown and time.monotonic() < end:
                page.wait_for_timeout(3_000)
                png = page.screenshot(timeout=90_000)
                shown, why = _pair_row_shown(png, pairs)
            (tmp_path / "inspect_blueprint.png").write_bytes(png)
            browser.close()
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # the wrapper script and the viewer binary it started
        proc.wait(10)
        log.close()
    if os.environ.get("UNISKILL_UPDATE_SCREENSHOT") == "1" and shown:
        (REPO / "docs" / "inspect_blueprint.png").write_bytes(png)
    assert shown, f"the pair row never showed a stored pair within {DEADLINE_S} s ({why}); see {tmp_path}"
    unexpected = [e for e in errors if not any(w in e.lower() for w in GPU_FALLBACK)]
    assert not unexpected, unexpected
    # What the page asked of the internet (web font, rerun's telemetry, version and examples
    # checks) was answered empty by local_only: nothing left the machine.
    assert all(u.split("/")[2].split(":")[0] not in LOCAL for u in external)
