"""Open a local HTML file in a real browser, in a process of its own:
``python -m tests.report_page_check FILE.html OUTDIR``.

Debian's chromium (``/usr/bin/chromium``, through playwright's ``executable_path``; no browser
download) loads ``file://FILE``; every request that is not ``file:`` or ``data:`` is refused and
noted (a self-contained page makes none). Writes OUTDIR/result.json: console errors, page errors,
refused URLs, and per <img> whether it decoded (complete and naturalWidth > 0). The test (tests/test_report.py) polls for the result with a hard deadline and kills
this process group, so a browser that hangs fails that test instead of hanging the suite."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"

IMAGES = """() => Array.from(document.images).map(img => ({
  alt: img.alt, complete: img.complete, width: img.naturalWidth, height: img.naturalHeight,
  scheme: img.currentSrc.split(':')[0]}))"""


def main(page_file: Path, out: Path) -> int:
    from playwright.sync_api import sync_playwright

    result = {"console_errors": [], "page_errors": [], "refused": [], "images": []}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"], timeout=20_000)
        page = browser.new_page(viewport={"width": 1200, "height": 900})

        def route(r):
            scheme = r.request.url.split(":", 1)[0]
            if scheme in ("file", "data"):
                r.continue_()
            else:
                result["refused"].append(r.request.url)
                r.abort()

        page.route("**/*", route)
        page.on("console", lambda msg: result["console_errors"].append(msg.text) if msg.type == "error" else None)
        page.on("pageerror", lambda exc: result["page_errors"].append(str(exc)))
        page.goto(page_file.resolve().as_uri(), wait_until="load", timeout=20_000)
        # Wait for every image to settle (data: URIs decode asynchronously).
        page.wait_for_function("() => Array.from(document.images).every(i => i.complete)", timeout=10_000)
        result["images"] = page.evaluate(IMAGES)
        result["title"] = page.title()
        browser.close()
    tmp = out / "result.tmp"
    tmp.write_text(json.dumps(result))
    os.replace(tmp, out / "result.json")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
