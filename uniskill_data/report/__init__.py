"""``uniskill-data report DIR --out report.html``: one self-contained HTML page about a built
dataset (tables, PNG plots and JPEG thumbnails embedded as data: URIs, no script, no external
resource), so it opens from disk in any browser and can be mailed or archived as one file.

gather.py reads the manifest and a bounded sample of episodes, plots.py draws the figures,
page.py writes the HTML."""

from __future__ import annotations

from pathlib import Path


def write_report(dataset: str | Path, out: str | Path, *, episodes: int = 16, seed: int = 0) -> Path:
    from uniskill_data.report.gather import gather
    from uniskill_data.report.page import render

    facts = gather(dataset, episodes_per_source=episodes, seed=seed)
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(render(facts), encoding="utf-8")
    tmp.replace(out)
    return out
