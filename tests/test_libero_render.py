"""LIBERO orientation checked through a real robosuite render, not a fixture's belief.

One robosuite scene is rendered twice, with ``macros.IMAGE_CONVENTION = "opengl"`` (what LIBERO's
files store) and ``"opencv"`` (robosuite's own upright conversion), from the same simulator state.
The opengl frames are written in the LIBERO HDF5 layout; the ``libero`` source must give back the
opencv frames exactly: not mirrored, not upside down.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.formats import libero as fixture
from uniskill_data.sources.libero import LiberoSource

SIZE, STEPS = 64, 3
CAMERAS = {"agentview": "agentview", "eye_in_hand": "robot0_eye_in_hand"}  # LIBERO name -> robosuite name

# Runs in a fresh interpreter: the GL backend must be chosen before mujoco is first imported,
# and the convention macro is read when an environment builds its camera sensors.
RENDER = """
import json, sys
import numpy as np
from uniskill_data.robosuite.envs import env_spec
import robosuite, robosuite.macros as macros

cams = json.loads(sys.argv[2])
spec = env_spec("Lift", "Panda", cameras=cams, size={size})
envs = {{}}
for convention in ("opengl", "opencv"):
    macros.IMAGE_CONVENTION = convention
    np.random.seed(spec.model_seed)
    envs[convention] = robosuite.make(**spec.make_kwargs())
    envs[convention].reset()
rng = np.random.default_rng(0)
out = {{f"{{conv}}/{{cam}}": [] for conv in envs for cam in cams}}
state = envs["opengl"].sim.get_state().flatten()
for step in range({steps}):
    for conv, env in envs.items():
        env.sim.set_state_from_flattened(state)  # the very same scene for both conventions
        env.sim.forward()
        obs = env._get_observations(force_update=True)
        for cam in cams:
            out[f"{{conv}}/{{cam}}"].append(obs[f"{{cam}}_image"])
    envs["opengl"].step(rng.uniform(-1, 1, envs["opengl"].action_dim))
    state = envs["opengl"].sim.get_state().flatten()
np.savez(sys.argv[1], **{{k: np.stack(v) for k, v in out.items()}})
"""


@pytest.fixture(scope="module")
def renders(tmp_path_factory) -> dict[str, np.ndarray]:
    pytest.importorskip("robosuite")
    out = tmp_path_factory.mktemp("render") / "frames.npz"
    proc = subprocess.run(
        [sys.executable, "-c", RENDER.format(size=SIZE, steps=STEPS), str(out), json.dumps(list(CAMERAS.values()))],
        capture_output=True, text=True, timeout=240, cwd=Path(__file__).resolve().parents[1],
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dict(np.load(out))


@pytest.fixture(scope="module")
def libero_file(renders, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("libero") / "LIVING_ROOM_SCENE1_pick_up_the_cube_demo.hdf5"
    images = {name: renders[f"opengl/{cam}"] for name, cam in CAMERAS.items()}
    fixture.write_task_file(path, "pick up the cube", [0], STEPS, SIZE, images=images)
    return path


def frames(path: Path, camera: str, **options) -> np.ndarray:
    src = LiberoSource(LiberoSource.Options(path=str(path), embodiment="franka", cameras=[camera], **options))
    (ref,) = src.list_episodes()
    return np.stack(list(src.open_episode(ref).iter_frames()))


@pytest.mark.timeout(300)
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_source_gives_robosuites_opencv_frames_exactly(renders, libero_file, camera):
    opencv, opengl = renders[f"opencv/{CAMERAS[camera]}"], renders[f"opengl/{CAMERAS[camera]}"]
    # The check can fail: the scene is neither left-right nor top-bottom symmetric, and the two
    # conventions really differ.
    assert not np.array_equal(opencv, opencv[:, :, ::-1]) and not np.array_equal(opencv, opencv[:, ::-1])
    assert not np.array_equal(opencv, opengl)
    np.testing.assert_array_equal(frames(libero_file, camera), opencv)


@pytest.mark.timeout(300)
def test_rot180_is_the_mirrored_upright_frame(renders, libero_file):
    """OpenVLA's convention, kept as an option: the stored frame turned 180 degrees, which is
    robosuite's upright frame mirrored left-right."""
    opencv = renders["opencv/agentview"]
    np.testing.assert_array_equal(frames(libero_file, "agentview", orientation="rot180"), opencv[:, :, ::-1])
