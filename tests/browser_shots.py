"""The whole browser part of the viewer test, in a process of its own:
``python -m tests.browser_shots FILE.rrd OUTDIR SECONDS``.

Serves FILE.rrd with ``rerun --web-viewer`` on localhost, opens it in Debian's chromium through
playwright (WebGL on SwiftShader), answers every request that is not to localhost with an empty
body, and writes a screenshot to OUTDIR/shot-N.png every few seconds, the console errors to
OUTDIR/errors.jsonl and the refused URLs to OUTDIR/external.jsonl, until OUTDIR/stop appears or
SECONDS pass. OUTDIR/progress.jsonl says how far it got (for the parent's failure message).

Nothing of it runs in the pytest process: a chromium that dies under SwiftShader can leave
playwright's driver and the viewer spinning forever, and nothing inside the test process could
then interrupt them (pytest-timeout's signal never fired). It runs under tests/browser_watchdog.py,
which kills every process of the run at its deadline (they all carry the run's marker in their
environment, the browser too: playwright starts it in a process group of its own, so a group
kill alone would miss it); the test (tests/test_inspect_browser.py) polls these files."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
SWIFTSHADER = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
LOCAL = ("127.0.0.1", "localhost")
VIEWPORT = {"width": 1024, "height": 640}
REPO = Path(__file__).resolve().parent.parent


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_listening(port: int, proc: subprocess.Popen, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"rerun --web-viewer exited with {proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"rerun --web-viewer did not listen on 127.0.0.1:{port} within {seconds} s")


def serve(rrd: Path, out: Path) -> tuple[subprocess.Popen, str]:
    """Start the web viewer on free localhost ports; returns it and the URL that opens the recording."""
    web, grpc = _port(), _port()
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun"
    env = dict(os.environ, BROWSER="true", RERUN_ANALYTICS="false")  # it must not open a browser itself
    cmd = [exe, str(rrd), "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(web), "--port", str(grpc)]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=(out / "rerun.log").open("w"),
                            stderr=subprocess.STDOUT, env=env)
    _wait_listening(web, proc, 120)
    return proc, f"http://127.0.0.1:{web}/?renderer=webgl&url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"


def main(rrd: Path, out: Path, seconds: float) -> int:
    from playwright.sync_api import sync_playwright

    end = time.monotonic() + seconds
    files = {n: (out / f"{n}.jsonl").open("a") for n in ("errors", "external", "progress")}

    def note(name: str, text: str) -> None:
        files[name].write(json.dumps(text) + "\n")
        files[name].flush()

    viewer, url = serve(rrd, out)
    note("progress", "viewer listening")
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=SWIFTSHADER, timeout=60_000)
            note("progress", "chromium started")
            page = browser.new_page(viewport=VIEWPORT)

            def local_only(route):
                if route.request.url.split("/")[2].split(":")[0] in LOCAL:
                    route.continue_()
                else:  # never fetched: web fonts, telemetry, version checks
                    note("external", route.request.url)
                    route.fulfill(status=200, body="", content_type="text/css")

            page.route("**/*", local_only)
            page.on("console", lambda msg: note("errors", msg.text) if msg.type == "error" else None)
            page.on("pageerror", lambda exc: note("errors", f"page error: {exc}"))
            page.goto(url, timeout=max(1.0, end - time.monotonic()) * 1000)
            note("progress", "page loaded")
            i, wait = 0, 8_000  # the viewer takes a while under SwiftShader: each screenshot costs a frame
            while time.monotonic() < end and not (out / "stop").exists():
                page.wait_for_timeout(wait)
                wait = 3_000
                tmp = out / "shot.tmp.png"
                # No timeout of its own to speak of: under load one screenshot took over a minute,
                # and the parent's deadline bounds the whole run anyway.
                tmp.write_bytes(page.screenshot(timeout=max(1.0, end - time.monotonic()) * 1000))
                os.replace(tmp, out / f"shot-{i:04d}.png")
                i += 1
            browser.close()
    finally:
        viewer.kill()
        viewer.wait(10)
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2]), float(sys.argv[3])))
