"""A real browser in its own process: ``python -m tests.browser_shots URL OUTDIR SECONDS``.

Opens URL in Debian's chromium through playwright (WebGL on SwiftShader), answers every request
that is not to localhost with an empty body, and writes a screenshot to OUTDIR/shot-N.png every
few seconds, the console errors to OUTDIR/errors.jsonl and the refused URLs to
OUTDIR/external.jsonl, until OUTDIR/stop appears or SECONDS pass.

Kept out of the pytest process on purpose: a chromium that dies under SwiftShader can leave
playwright's driver waiting forever, and nothing in the test process could then interrupt it
(pytest-timeout's signal never fired). The test polls these files and kills this process group."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
SWIFTSHADER = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
LOCAL = ("127.0.0.1", "localhost")
VIEWPORT = {"width": 1024, "height": 640}


def main(url: str, out: Path, seconds: float) -> int:
    from playwright.sync_api import sync_playwright

    errors, external = (out / "errors.jsonl").open("a"), (out / "external.jsonl").open("a")

    def note(f, text: str) -> None:
        f.write(json.dumps(text) + "\n")
        f.flush()

    end = time.monotonic() + seconds
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=SWIFTSHADER, timeout=30_000)
        page = browser.new_page(viewport=VIEWPORT)

        def local_only(route):
            if route.request.url.split("/")[2].split(":")[0] in LOCAL:
                route.continue_()
            else:  # never fetched: web fonts, telemetry, version checks
                note(external, route.request.url)
                route.fulfill(status=200, body="", content_type="text/css")

        page.route("**/*", local_only)
        page.on("console", lambda msg: note(errors, msg.text) if msg.type == "error" else None)
        page.on("pageerror", lambda exc: note(errors, f"page error: {exc}"))
        page.goto(url, timeout=30_000)
        i = 0
        while time.monotonic() < end and not (out / "stop").exists():
            page.wait_for_timeout(3_000)
            tmp = out / "shot.tmp.png"
            tmp.write_bytes(page.screenshot(timeout=60_000))
            os.replace(tmp, out / f"shot-{i:04d}.png")
            i += 1
        browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], Path(sys.argv[2]), float(sys.argv[3])))
