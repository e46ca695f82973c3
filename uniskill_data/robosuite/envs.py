"""Building robosuite environments for scripted demos: the headless GL backend, and an
``EnvSpec`` that holds every argument needed to rebuild an environment exactly (it is written
next to each dataset so episodes can be replayed). The task and robot catalogue and the argument
checks are in ``catalog.py``.

robosuite and mujoco are imported inside functions: ``uniskill-data --help`` must not pay for
them, and the GL backend has to be chosen before mujoco is first imported.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

from pydantic import BaseModel, ConfigDict

# The catalogue and argument checks live in catalog.py (no heavy imports); re-exported here.
from uniskill_data.robosuite.catalog import (  # noqa: F401
    CAMERAS,
    CONTROL_FREQ,
    CONTROLLER,
    GL_PACKAGES,
    ROBOTS,
    TASKS,
    RobosuiteError,
    TaskSpec,
    check_cameras,
    check_demo_args,
    check_demo_out,
    check_robot,
    check_task,
)


class EnvSpec(BaseModel):
    """Everything ``robosuite.make`` is called with, so a dataset can rebuild its environment."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: str
    robot: str
    env_name: str
    controller: str = CONTROLLER
    controller_config: dict[str, Any]
    control_freq: int = CONTROL_FREQ
    cameras: list[str]
    size: int
    render: bool
    depth: bool = False  # render each camera's depth too (camera_depths)
    # robosuite samples some model parameters (e.g. Lift's cube size) from numpy's global
    # generator while it builds the model, so building is seeded too.
    model_seed: int = 0
    env_kwargs: dict[str, Any] = {}

    def make_kwargs(self) -> dict[str, Any]:
        return dict(
            env_name=self.env_name,
            robots=self.robot,
            controller_configs=self.controller_config,
            control_freq=self.control_freq,
            has_renderer=False,
            has_offscreen_renderer=self.render,
            use_camera_obs=self.render,
            use_object_obs=True,
            camera_names=list(self.cameras) if self.render else "agentview",
            camera_depths=self.render and self.depth,
            camera_heights=self.size,
            camera_widths=self.size,
            # The scripted controller decides when an attempt ends; a soft reset keeps the
            # compiled model between attempts (a hard reset recompiles the XML, ~1 s each).
            ignore_done=True,
            hard_reset=False,
            reward_shaping=False,
            **self.env_kwargs,
        )


def env_spec(
    task: str, robot: str, *, cameras: list[str], size: int, render: bool = True, model_seed: int = 0,
    depth: bool = False,
) -> EnvSpec:
    spec = check_demo_args(task, robot, cameras=cameras, size=size, render=render)
    _import_robosuite(render)
    from robosuite.controllers import load_composite_controller_config

    controller_config = load_composite_controller_config(controller="BASIC", robot=robot)
    arm = controller_config["body_parts"]["right"]
    if arm["type"] != CONTROLLER or arm["input_type"] != "delta":
        raise RobosuiteError(
            f"robosuite's BASIC controller for {robot} is {arm['type']}/{arm['input_type']}, expected {CONTROLLER}/delta"
        )
    return EnvSpec(
        task=task,
        robot=robot,
        env_name=spec.env_name,
        controller_config=controller_config,
        cameras=list(cameras),
        size=size,
        render=render,
        depth=depth,
        model_seed=model_seed,
        env_kwargs=dict(spec.env_kwargs),
    )


def make_env(spec: EnvSpec):
    """Build the robosuite environment described by ``spec``."""
    import numpy as np

    robosuite = _import_robosuite(spec.render)
    np.random.seed(spec.model_seed)
    return robosuite.make(**spec.make_kwargs())


# --- GL backend ---------------------------------------------------------------------------------

_GL_PROBE = """
import os, mujoco
from mujoco import {backend} as gl
ctx = gl.GLContext(16, 16)
ctx.make_current()
ctx.free()
"""


def _probe_gl(backend: str) -> str | None:
    """Try to open an offscreen GL context with ``backend`` in a fresh interpreter (PyOpenGL fixes
    its platform at first import, so a failed backend cannot be retried in this process).
    Returns None on success, else the error text."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    proc = subprocess.run(
        [sys.executable, "-c", _GL_PROBE.format(backend=backend)], env=env, capture_output=True, text=True, timeout=120
    )
    if proc.returncode == 0:
        return None
    return (proc.stderr.strip().splitlines() or ["exit code %d" % proc.returncode])[-1]


_gl_backend: str | None = None


def select_gl_backend() -> str:
    """Pick the headless GL backend (EGL first, then OSMesa), set MUJOCO_GL and
    PYOPENGL_PLATFORM, and return its name. A MUJOCO_GL already set by the user is honoured but
    still checked."""
    global _gl_backend
    if _gl_backend is not None:
        return _gl_backend
    wanted = os.environ.get("MUJOCO_GL")
    candidates = [wanted] if wanted else ["egl", "osmesa"]
    if "mujoco" in sys.modules and not wanted:
        candidates = ["egl"]  # mujoco already imported without MUJOCO_GL: too late to choose
    failures = []
    for backend in candidates:
        if backend not in GL_PACKAGES:
            raise RobosuiteError(f"MUJOCO_GL={backend!r} cannot render headless; unset it or use egl or osmesa")
        error = _probe_gl(backend)
        if error is None:
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            _gl_backend = backend
            return backend
        failures.append(f"{backend}: {error}")
    install = " ".join(GL_PACKAGES[b] for b in candidates)
    raise RobosuiteError(
        "no headless OpenGL backend works for MuJoCo rendering (" + "; ".join(failures) + "). "
        f"On Debian/Ubuntu install them with: apt-get install {install}"
    )


def _import_robosuite(render: bool):
    if render:
        select_gl_backend()
    else:
        os.environ.setdefault("MUJOCO_GL", "egl")  # mujoco needs some value; nothing is rendered
    import logging

    import robosuite
    import robosuite.macros as macros

    # robosuite renders with OpenGL's bottom-up rows unless told otherwise; "opencv" gives
    # upright images (row 0 = top of the picture).
    macros.IMAGE_CONVENTION = "opencv"
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    _patch_sawyer_meshes()
    return robosuite


def _patch_sawyer_meshes() -> None:
    """Two fixes for robosuite 1.5's Sawyer under mujoco 3.3:

    - mujoco rejects its tiny visual head meshes ("mesh volume is too small: robot0_head_1")
      when it computes their inertia from the convex hull; compute it from the surface instead,
      as mujoco's message suggests (the head body has an explicit inertial, so nothing changes);
    - the first link's collision mesh rests on the arm base's (distance 0), and the friction of
      that contact holds joint 0, so the arm cannot swing sideways; exclude that pair, which is
      a joint, not a collision.
    """
    from robosuite.models.robots.manipulators.sawyer_robot import Sawyer
    import xml.etree.ElementTree as ET

    if getattr(Sawyer, "_uniskill_patched", False):
        return
    original_init = Sawyer.__init__

    def init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        for mesh in self.asset.findall("mesh"):
            if "head" in mesh.get("name", ""):
                mesh.set("inertia", "shell")
        prefix = self.naming_prefix
        ET.SubElement(self.contact, "exclude", body1=prefix + "right_arm_base_link", body2=prefix + "right_l0")

    Sawyer.__init__ = init
    Sawyer._uniskill_patched = True
