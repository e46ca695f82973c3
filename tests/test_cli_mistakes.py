"""Every mistake of issue 15 through the installed ``uniskill-data`` command, as a user makes it:
each must exit 2 with one line on stderr naming what is wrong, print no traceback, and be
answered before robosuite, lerobot or torch is imported.

Imports are observed with ``PYTHONPROFILEIMPORTTIME=1`` (the interpreter's own ``-X importtime``
report on stderr, one line per module imported), not with a hook of ours: it is what the process
really loaded before it answered."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

from tests.conftest import REPO, SHARED_DATA

EXE = REPO / ".venv" / "bin" / "uniskill-data"
HEAVY = ("torch", "lerobot", "robosuite", "mujoco")
LEROBOT = SHARED_DATA / "lerobot" / "lerobot_v21_unitree_g1_ep29"
ROSBAG = SHARED_DATA / "rosbag"

pytestmark = [
    pytest.mark.timeout(180),
    pytest.mark.skipif(not EXE.exists(), reason=".venv/bin/uniskill-data not set up (run make setup)"),
]


def run(args: list[str], cwd: Path, env: dict | None = None) -> tuple[int, str, str, set[str]]:
    """(exit code, stdout, stderr without the import report, top-level packages imported)."""
    res = subprocess.run(
        [str(EXE), *args], cwd=cwd, capture_output=True, text=True, timeout=150,
        env={**os.environ, "PYTHONPROFILEIMPORTTIME": "1", **(env or {})},
    )
    imported, err = set(), []
    for line in res.stderr.splitlines():
        m = re.match(r"import time:\s+[\d\s]+\|\s*[\d\s]+\|\s*([\w.]+)\s*$", line)
        if m:
            imported.add(m.group(1).split(".")[0])
        elif not line.startswith("import time:"):
            err.append(line)
    return res.returncode, res.stdout, "\n".join(err), imported


def assert_rejected(args, cwd, *needles, env=None):
    code, out, err, imported = run(args, cwd, env)
    assert code == 2, (code, out, err)
    assert "Traceback" not in err + out, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line, got:\n{err}"
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert not imported & set(HEAVY), f"answered only after importing {sorted(imported & set(HEAVY))}"
    return lines[0]


@pytest.fixture
def good_pipeline(video_dir, tmp_path) -> Path:
    p = tmp_path / "good.yaml"
    p.write_text(
        f"sources:\n  - {{kind: video_folder, name: clips, path: {video_dir['root']}, embodiment: human}}\n"
        "frames: {size: 32}\n"
    )
    return p


@pytest.fixture(scope="module")
def built(video_dir, tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("mistakes")
    p = tmp / "p.yaml"
    p.write_text(
        f"sources:\n  - {{kind: video_folder, name: clips, path: {video_dir['root']}, embodiment: human}}\n"
        "frames: {size: 32}\npairs: {per_episode: 2}\n"
    )
    code, out, err, _ = run(["build", str(p), "--out", str(tmp / "ds"), "--workers", "1", "-q"], tmp)
    assert code == 0, err
    return tmp / "ds"


# --- a source that is not there is a configuration error, not an empty source ------------------


def test_missing_source_root_in_a_two_source_pipeline(video_dir, tmp_path):
    p = tmp_path / "two.yaml"
    p.write_text(
        "sources:\n"
        f"  - {{kind: video_folder, name: human, path: {video_dir['root']}, embodiment: human}}\n"
        "  - {kind: video_folder, name: robot, path: no/such/videos, embodiment: franka}\n"
        "frames: {size: 32}\n"
    )
    line = assert_rejected(["build", str(p), "--out", str(tmp_path / "o")], tmp_path, "sources[1].path (robot)",
                           "does not exist", "--allow-empty-sources")
    assert str(tmp_path / "no/such/videos") in line
    assert not (tmp_path / "o").exists()  # checked before the build started


def test_allow_empty_sources_keeps_the_old_behaviour(video_dir, tmp_path):
    p = tmp_path / "two.yaml"
    p.write_text(
        "sources:\n"
        f"  - {{kind: video_folder, name: human, path: {video_dir['root']}, embodiment: human}}\n"
        "  - {kind: video_folder, name: robot, path: no/such/videos, embodiment: franka}\n"
        "frames: {size: 32}\npairs: {per_episode: 2}\n"
    )
    code, out, err, _ = run(["build", str(p), "--out", str(tmp_path / "o"), "--workers", "1", "--allow-empty-sources"],
                            tmp_path)
    assert code == 0, err
    assert "Traceback" not in err
    assert "sources[1].path (robot)" in err and "building anyway" in err
    assert "warning: no episodes from robot" in out


def test_lerobot_camera_the_dataset_lacks(tmp_path):
    if not LEROBOT.exists():
        pytest.skip(f"real sample {LEROBOT} is not on this machine")
    p = tmp_path / "lr.yaml"
    p.write_text(f"sources:\n  - {{kind: lerobot, path: {LEROBOT}, embodiment: g1, cameras: [cam_hihg]}}\n")
    assert_rejected(["build", str(p), "--out", str(tmp_path / "o")], tmp_path, "sources[0].cameras (lerobot)",
                    "'cam_hihg'", "observation.images.cam_high")


def test_rosbag_topic_no_bag_has(tmp_path):
    if not ROSBAG.exists():
        pytest.skip(f"real sample {ROSBAG} is not on this machine")
    p = tmp_path / "rb.yaml"
    p.write_text(f"sources:\n  - {{kind: rosbag, path: {ROSBAG}, embodiment: spot, topics: [/spot/camera/hand]}}\n")
    assert_rejected(["build", str(p), "--out", str(tmp_path / "o")], tmp_path, "sources[0].topics (rosbag)",
                    "/spot/camera/hand is in none of the bags", "/spot/camera/hand_color/image")


# --- what used to be tracebacks -----------------------------------------------------------------


def test_build_out_is_an_existing_file(good_pipeline, tmp_path):
    (tmp_path / "taken").write_text("x")
    assert_rejected(["build", str(good_pipeline), "--out", str(tmp_path / "taken")], tmp_path, "--out", "is a file")


@pytest.mark.parametrize(
    "override, needles",
    [
        ("sources.5.path=/x", ["--set sources.5.path", "has 1 entries", "no 5"]),
        ("sources.name=x", ["--set sources.name", "sources is a list; use an index"]),
    ],
)
def test_bad_set_key(good_pipeline, tmp_path, override, needles):
    assert_rejected(["build", str(good_pipeline), "--out", str(tmp_path / "o"), "--set", override], tmp_path, *needles)


@pytest.mark.parametrize("workers", ["0", "-2", "two"])
def test_bad_worker_count(good_pipeline, tmp_path, workers):
    assert_rejected(["build", str(good_pipeline), "--out", str(tmp_path / "o"), f"--workers={workers}"], tmp_path,
                    "argument --workers")


def test_info_plot_into_a_missing_folder(built, tmp_path):
    assert_rejected(["info", str(built), "--plot", "/nodir/x.png"], tmp_path, "--plot", "folder /nodir does not exist")


def test_info_plot_unsupported_format(built, tmp_path):
    assert_rejected(["info", str(built), "--plot", "x.rrd"], tmp_path, "--plot", "'.rrd'", ".png, .svg, .pdf")


def test_inspect_negative_limit(built, tmp_path):
    assert_rejected(["inspect", str(built), "--limit", "-1", "--save", "x.rrd"], tmp_path, "--limit", "-1")


def test_inspect_save_must_be_a_recording(built, tmp_path):
    assert_rejected(["inspect", str(built), "--save", "x.png"], tmp_path, "--save", "'.png'", ".rrd")
    assert not (tmp_path / "x.png").exists()


# --- slow rejections ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--task", "Lfit", "--robot", "Panda"], "unknown task 'Lfit'"),
        (["--task", "Lift", "--robot", "Pnda"], "unknown robot 'Pnda'"),
        (["--task", "Lift", "--robot", "Panda", "--cameras", "top"], "unknown camera(s) 'top'"),
        (["--task", "Lift", "--robot", "Panda", "--size", "8"], "image size 8 is out of range"),
        (["--task", "Lift", "--robot", "Panda", "--episodes", "0"], "argument --episodes"),
    ],
)
def test_robosuite_demos_bad_argument_answers_before_heavy_imports(tmp_path, args, needle):
    base = ["robosuite-demos", "--episodes", "1", "--out", str(tmp_path / "demos")]
    assert_rejected(base + args, tmp_path, needle)
    assert not (tmp_path / "demos").exists()


def test_robosuite_replay_of_a_folder_that_is_no_demo_dataset(tmp_path):
    assert_rejected(["robosuite-replay", str(tmp_path)], tmp_path, "robosuite_env.json is missing")


# --- smaller ------------------------------------------------------------------------------------


def test_cache_info_on_a_new_folder_creates_nothing(tmp_path):
    code, out, err, _ = run(["cache", "info", "--cache", str(tmp_path / "new" / "dir")], tmp_path)
    assert code == 0 and "Traceback" not in err, err
    assert "no depth cache here" in out
    assert not (tmp_path / "new").exists()


def test_help_promises_only_commands_that_exist(tmp_path):
    # Issue 15: --help once promised training that did not exist. Training has landed since:
    # every command --help lists must now answer its own --help.
    code, out, _, imported = run(["--help"], tmp_path)
    assert code == 0 and not imported & set(HEAVY)
    listed = re.findall(r"^    (\w[\w-]*)\s{2,}", out, flags=re.M)
    assert {"build", "train", "skills"} <= set(listed), listed
    for command in listed:
        assert run([command, "--help"], tmp_path)[0] == 0, command


@pytest.mark.parametrize("override", ["sources.5.path=/x", "sources.name=x"])
def test_bad_set_key_answers_before_the_schema_imports(good_pipeline, tmp_path, override):
    """The schema imports every source format (numpy, OpenCV: about a second); a bad --set key
    needs only the YAML."""
    code, _, err, imported = run(["build", str(good_pipeline), "--out", str(tmp_path / "o"), "--set", override], tmp_path)
    assert code == 2 and "--set" in err
    assert not imported & {"numpy", "cv2", "av"}, sorted(imported & {"numpy", "cv2", "av"})


@pytest.mark.parametrize("content, needle", [
    (b"sources: 5\n", "sources"),              # a number where the list of sources belongs
    (b"- a\n- b\n", "pipeline"),               # a YAML list, not a mapping
    (b"\x7fELF\x02\x01\x01\x00\xff\xfe\x00\x00", "not a text file"),  # a binary given as the pipeline
])
def test_malformed_pipeline_files(tmp_path, content, needle):
    p = tmp_path / "p.yaml"
    p.write_bytes(content)
    assert_rejected(["build", str(p), "--out", str(tmp_path / "out")], tmp_path, needle)
