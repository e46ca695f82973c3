"""``uniskill-data report``: one self-contained HTML page, checked for its numbers against the
manifest and opened in a real browser (Debian's chromium via playwright, in a child process with
a hard deadline): it loads with no console error, fetches nothing, and every image decodes."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import pytest

from tests.fixtures.curation import write_clips
from tests.test_filters import ALL, NAMES
from uniskill_data.build import run_build
from uniskill_data.cli import main
from uniskill_data.config import load_pipeline

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
DEADLINE_S = 28  # the browser's whole run (13-16 s at a load average of 23 on the 2-core machine)


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.tags, self.rows = [], set(), []
        self._row = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.add(tag)
        if tag == "img":
            self.imgs.append(a)
        for k in ("src", "href"):
            if k in a and not a[k].startswith("data:"):
                self.imgs.append({"external": a[k]})
        if tag == "tr":
            self._row = []

    def handle_data(self, data):
        if self._row is not None and data.strip():
            self._row.append(data.strip())

    def handle_endtag(self, tag):
        if tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    write_clips(root / "clips")
    sources = [{"kind": "video_folder", "path": str(root / "clips" / n), "embodiment": "human", "name": n} for n in NAMES]
    cfg = load_pipeline(data={"sources": sources, "filters": ALL, "frames": {"size": 64}, "pairs": {"per_episode": 40},
                              "splits": {"val": 0.5}})
    manifest = run_build(cfg, root / "ds", workers=1, progress=False)
    assert main(["report", str(root / "ds"), "--out", str(root / "report.html")]) == 0
    return manifest, root / "report.html"


def test_the_page_shows_the_manifest_numbers_and_embeds_everything(report):
    manifest, html = report
    page = _Page()
    page.feed(html.read_text())
    assert "script" not in page.tags and not [i for i in page.imgs if "external" in i]
    rows = {}
    for r in page.rows:  # the Sources table comes first: each source's first row
        if r and r[0] in {s.name for s in manifest.sources}:
            rows.setdefault(r[0], r)
    for s in manifest.sources:
        assert rows[s.name][3:8] == [f"{s.episodes:,}", f"{s.skipped:,}", f"{s.frames:,}", f"{s.pairs:,}", f"{s.duration_s / 3600:.3f}"]
    # Split sizes: the pairs of each split, summed from the episodes themselves.
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard

    _, root = load_manifest(html.parent / "ds")
    by = {}
    for sh in manifest.shards:
        for ep in iter_shard(root / sh.path):
            key = (ep.meta["source"], ep.meta["split"])
            by[key] = by.get(key, 0) + len(ep.meta["pairs"])
    for s in manifest.sources:
        assert rows[s.name][8:11] == [f"{by.get((s.name, sp), 0):,}" for sp in ("train", "val", "test")]
    alts = [i["alt"] for i in page.imgs]
    n_rejects = sum(len(es) for by in manifest.report.rejects.values() for es in by.values())
    assert alts.count("k histogram per source") == 1 and alts.count("pair motion histogram") == 1
    assert sum("rejected by reason" in a for a in alts) == 3  # pairs, episodes, frames
    assert sum(bool(re.search(r" \[\d+(-\d+)?\]$", a)) for a in alts) == n_rejects > 0
    strips = [a for a in alts if re.search(r" t=\d+ k=", a)]
    assert sorted(a.split()[0] for a in strips) == ["cut.mp4"] * 2 + ["frozen.mp4"] * 2 + ["moving.mp4"] * 2  # 2 per episode read
    for reason in ("scene_cut", "frozen", "exposure", "static", "duplicates"):
        assert f": {reason}</h3>" in html.read_text()


@pytest.mark.timeout(60)
def test_the_page_opens_in_a_real_browser(report, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: `make setup` installs Debian's chromium (scripts/bootstrap.sh)")
    _, html = report
    log = (tmp_path / "browser.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "tests.report_page_check", str(html), str(tmp_path)],
                            cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    result = tmp_path / "result.json"
    try:
        end = time.monotonic() + DEADLINE_S
        while not result.exists() and proc.poll() is None and time.monotonic() < end:
            time.sleep(0.2)
    finally:  # chromium, playwright's driver and the script: the whole group, whatever happened
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # a chromium child that outlived its parent
        except ProcessLookupError:
            pass
        log.close()
    assert result.exists(), f"no result within {DEADLINE_S} s (exit {proc.returncode}): {(tmp_path / 'browser.log').read_text()[-2000:]}"
    r = json.loads(result.read_text())
    assert r["console_errors"] == [] and r["page_errors"] == [], r
    assert r["refused"] == [], "the page fetched something: it must be self-contained"
    assert r["title"] == "uniskill-data report"
    assert len(r["images"]) >= 10
    bad = [i for i in r["images"] if not (i["complete"] and i["width"] > 0 and i["height"] > 0)]
    assert bad == [] and {i["scheme"] for i in r["images"]} == {"data"}, bad
