"""`inspect` shows what the filters rejected: the rejects a build keeps (`filters.write_rejects`)
are logged on their own entity paths, `rejects/<reason>/<source>/<n>/<i>/{image,info}`, with the
reason in their facts, and the layout gets a rejects tab. Checked on real H.264 clips whose truth
is known (a hard cut between two differently tinted scenes, a stretch of repeated frames), by
reading the .rrd back with rerun's own reader."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.fixtures.curation import CUT, FROZEN, N, texture, view, write_frames
from tests.test_inspect_blueprint import _entity_rows, blueprint_views
from uniskill_data.cli import main


@pytest.fixture(scope="module")
def filtered(tmp_path_factory):
    root = tmp_path_factory.mktemp("rej")
    a, b = texture(1, (0.4, 1.0, 0.5)), texture(2, (1.0, 0.45, 0.3))  # a greenish scene, a reddish one
    write_frames(root / "cut" / "cut.mp4", [view(a, i) if i < CUT else view(b, i) for i in range(N)])
    write_frames(root / "frozen" / "frozen.mp4", [view(a, i if i <= 30 else (30 if i < 50 else i - 19)) for i in range(N)])
    pipe = root / "p.yaml"
    pipe.write_text(
        "sources:\n"
        f"  - {{kind: video_folder, name: cut, path: {root / 'cut'}, embodiment: human}}\n"
        f"  - {{kind: video_folder, name: frozen, path: {root / 'frozen'}, embodiment: human}}\n"
        "filters: {scene_cut: {}, frozen: {}, write_rejects: true}\n"
        "pairs: {per_episode: 4, seed: 0}\nframes: {size: 64}\n"
    )
    out = root / "ds"
    assert main(["build", str(pipe), "--out", str(out), "--workers", "1", "--no-progress", "-q"]) == 0
    return out


def _text(rrd, path: str) -> str:
    (row,) = _entity_rows(rrd, path)
    return row["TextDocument:text"][0] if isinstance(row["TextDocument:text"], list) else row["TextDocument:text"]


def _image(rrd, path: str) -> np.ndarray:
    (row,) = _entity_rows(rrd, path)
    assert row["static"]
    return cv2.imdecode(np.frombuffer(bytes(row["EncodedImage:blob"][0]), np.uint8), cv2.IMREAD_COLOR)


def test_rejected_pairs_are_logged_with_their_reason(filtered, tmp_path, capsys):
    rrd = tmp_path / "r.rrd"
    assert main(["inspect", str(filtered), "--save", str(rrd)]) == 0
    capsys.readouterr()
    views, _, paths = blueprint_views(rrd)
    cut = sorted({p.split("/")[5] for p in paths if p.startswith("/rejects/scene_cut/cut/0/")})
    assert cut, [p for p in paths if p.startswith("/rejects")]
    for i in cut:
        base = f"/rejects/scene_cut/cut/0/{i}"
        img = _image(rrd, f"{base}/image").astype(np.float32)  # BGR
        half = img.shape[1] // 2
        left, right = img[:, : half - 4].mean((0, 1)), img[:, half + 4 :].mean((0, 1))
        # A pair across the cut: frame t from the green scene, frame t+k from the red one.
        assert left[1] > left[2] and right[2] > right[1], (i, left, right)
        text = _text(rrd, f"{base}/info")
        assert "scene_cut" in text and "never drawn" in text and "**episode**: cut.mp4" in text
        t, j = (int(text.split(f"**{k}**: frame ")[1].split(" ")[0]) for k in ("t", "t+k"))
        assert t < CUT <= j, text
    frozen = sorted({p.split("/")[5] for p in paths if p.startswith("/rejects/frozen/frozen/")})
    assert frozen
    # The frozen clip's rejects are frames (a frame-level reason): each one of the repeats.
    for i in frozen:
        text = _text(rrd, f"/rejects/frozen/frozen/0/{i}/info")
        frame = int(text.split("frozen: frame ")[1].split(" ")[0])
        assert frame in FROZEN and "never an anchor" in text
    # The layout's rejects tab shows the selected episode's rejects (the cut clip, logged first).
    names = [n for n in views if n.startswith("scene_cut: ") and not n.endswith("(facts)")]
    assert len(names) == len(cut)
    for name in names:
        cls, origin = views[name]
        assert cls == "2D" and origin.lstrip("/").startswith("rejects/scene_cut/cut/0/") and origin.endswith("/image")
    # A kept pair's facts say what the filters rejected of its episode.
    facts = _text_latest(rrd, "/pairs/cut/0/info")
    assert "**filters**: kept;" in facts and "scene_cut" in facts


def _text_latest(rrd, path: str) -> str:
    rows = sorted(_entity_rows(rrd, path), key=lambda r: r["pair"])
    v = rows[-1]["TextDocument:text"]
    return v[0] if isinstance(v, list) else v
