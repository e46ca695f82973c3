"""Scripted demonstrators: one state machine per task over object and end-effector poses.

Each phase names a target position for the gripper site, a gripper command and an exit test;
the orientation is fixed per episode: gripper pointing down, turned about the world z axis to
square the fingers to the object (and, for the door, leant back). ``Demonstrator.act`` turns
the target into the 7-d OSC_POSE delta action robosuite expects: position and axis-angle deltas
in the robot base frame, scaled to [-1, 1], then the gripper (-1 open, +1 close, 0 hold).

Diversity comes from a seeded ``numpy.random.Generator``: small offsets of grasp and place
points, a per-episode speed, and Gaussian noise on every action. The same seed and start state
give the same actions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

OPEN, CLOSE = -1.0, 1.0
POS_SCALE = 0.05  # metres per unit action: robosuite's OSC_POSE output_max for position
ROT_SCALE = 0.5  # radians per unit action: its output_max for orientation
DOWN = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))  # gripper z axis pointing at the table


@dataclass(frozen=True)
class GripperProfile:
    """Per-gripper timing and geometry. Robotiq and Jaco fingers close slower than Panda's and
    their pads sit at a different depth from the grip site."""

    close_steps: int
    open_steps: int
    grasp_depth: float  # how far below an object's grasp point the grip site goes (m)
    opening: float  # free gap between the finger pads, open (m): pad centres less pad thickness, measured in robosuite 1.5
    # Jaco's fingers move a little per step for as long as the command is held, and from their
    # start half-closed would take ~100 steps to open fully and close again. Stop opening once
    # the first finger joint reaches this position (wide enough for a 4.4 cm cube).
    open_limit: float | None = None


GRIPPERS = {
    "PandaGripper": GripperProfile(close_steps=10, open_steps=8, grasp_depth=0.0, opening=0.078),
    "RethinkGripper": GripperProfile(close_steps=10, open_steps=8, grasp_depth=0.0, opening=0.059),
    "Robotiq85Gripper": GripperProfile(close_steps=18, open_steps=12, grasp_depth=0.005, opening=0.099),
    # not measured: taken as the 85's, which it opens wider than (so the gate is never too loose)
    "Robotiq140Gripper": GripperProfile(close_steps=20, open_steps=12, grasp_depth=0.005, opening=0.099),
    "JacoThreeFingerGripper": GripperProfile(close_steps=30, open_steps=20, grasp_depth=0.0, open_limit=0.75,
                                             opening=0.060),
}


class Scene:
    """Read-only view of the simulator the state machines need (world frame)."""

    def __init__(self, env):
        self.env = env
        robot = env.robots[0]
        self.robot = robot
        self.gripper = robot.gripper["right"]
        self.profile = GRIPPERS[type(self.gripper).__name__]
        self._eef_site = robot.eef_site_id["right"]
        self._base_body = env.sim.model.body_name2id(robot.robot_model.root_body)
        self.closing_axis_eef = self._closing_axis()

    @property
    def data(self):
        return self.env.sim.data

    def eef_pos(self) -> np.ndarray:
        return np.array(self.data.site_xpos[self._eef_site])

    def eef_rot(self) -> Rotation:
        return Rotation.from_matrix(np.array(self.data.site_xmat[self._eef_site]).reshape(3, 3))

    def base_rot(self) -> Rotation:
        return Rotation.from_matrix(np.array(self.data.body_xmat[self._base_body]).reshape(3, 3))

    def body_pos(self, body: str) -> np.ndarray:
        return np.array(self.data.body_xpos[self.env.sim.model.body_name2id(body)])

    def body_rot(self, body: str) -> Rotation:
        return Rotation.from_matrix(np.array(self.data.body_xmat[self.env.sim.model.body_name2id(body)]).reshape(3, 3))

    def site_pos(self, site: str) -> np.ndarray:
        return np.array(self.data.site_xpos[self.env.sim.model.site_name2id(site)])

    def finger_position(self) -> float:
        return float(self.data.qpos[self.robot._ref_gripper_joint_pos_indexes["right"][0]])

    def grasping(self, obj) -> bool:
        return bool(self.env._check_grasp(gripper=self.gripper, object_geoms=obj))

    def _closing_axis(self) -> np.ndarray:
        """Direction the fingers close along, in the eef frame (xy plane), from the pad geoms."""
        model = self.env.sim.model

        def centre(group: str) -> np.ndarray:
            names = self.gripper.important_geoms[group]
            return np.mean([self.data.geom_xpos[model.geom_name2id(n)] for n in names], axis=0)

        world = centre("left_fingerpad") - centre("right_fingerpad")
        local = self.eef_rot().inv().apply(world)
        local[2] = 0.0
        return local / np.linalg.norm(local)

    def yaw_for_closing_along(self, direction: np.ndarray, symmetry: float) -> float:
        """Yaw of a down-pointing gripper whose fingers close along world ``direction`` (xy),
        choosing among the ``symmetry``-periodic solutions the one nearest the current yaw."""
        axis_yaw = np.arctan2(self.closing_axis_eef[1], self.closing_axis_eef[0])
        # Under DOWN, eef x stays x and eef y flips, so a local yaw a maps to world yaw -a.
        wanted = np.arctan2(direction[1], direction[0]) + axis_yaw
        current = self.current_yaw()
        return current + _wrap(wanted - current, symmetry)

    def current_yaw(self) -> float:
        x_axis = self.eef_rot().apply([1.0, 0.0, 0.0])
        return float(np.arctan2(x_axis[1], x_axis[0]))


def _wrap(angle: float, period: float) -> float:
    return float((angle + period / 2) % period - period / 2)


@dataclass
class Phase:
    name: str
    target: Callable[[Scene], np.ndarray]  # gripper-site position (world)
    gripper: float
    until: Callable[[Scene, np.ndarray, int], bool]  # (scene, target, steps in this phase) -> done
    timeout: int
    speed: float = 1.0  # scales the position gain (slow near contact)


def reached(tol: float):
    return lambda scene, target, steps: bool(np.linalg.norm(scene.eef_pos() - target) < tol)


def above(xy_tol: float, z_tol: float):
    """Reached in the horizontal plane within ``xy_tol`` and in height within ``z_tol``: the
    gate before a descent, where being off sideways lands the fingers on the object."""

    def check(scene: Scene, target: np.ndarray, steps: int) -> bool:
        err = scene.eef_pos() - target
        return bool(np.linalg.norm(err[:2]) < xy_tol and abs(err[2]) < z_tol)

    return check


def wait(n: int):
    return lambda scene, target, steps: steps >= n


@dataclass
class Demonstrator:
    """Runs a list of phases; ``act`` returns the next action, ``done`` when all phases ended."""

    scene: Scene
    phases: list[Phase]
    yaw: Callable[[Scene], float]
    rng: np.random.Generator
    tilt: Callable[[Scene], np.ndarray] | None = None  # world rotation vector applied after the yaw
    gain: float = 10.0
    # Integral gain: some arms (Sawyer, whose joints carry robosuite's default armature) settle
    # short of an OSC goal under gravity and joint friction; integrating the residual error
    # closes that gap.
    integral_gain: float = 0.3
    action_noise: float = 0.02
    index: int = 0
    steps_in_phase: int = 0
    history: list[str] = field(default_factory=list)
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        self._yaw = self.yaw(self.scene)
        self._tilt = Rotation.from_rotvec(self.tilt(self.scene)) if self.tilt else Rotation.identity()

    @property
    def done(self) -> bool:
        return self.index >= len(self.phases)

    @property
    def phase(self) -> str:
        return self.phases[min(self.index, len(self.phases) - 1)].name

    def act(self) -> np.ndarray:
        phase = self.phases[self.index]
        while self.steps_in_phase >= phase.timeout or phase.until(
            self.scene, phase.target(self.scene), self.steps_in_phase
        ):
            self.history.append(f"{phase.name}:{self.steps_in_phase}")
            self.index += 1
            self.steps_in_phase = 0
            self._integral = np.zeros(3)
            if self.done:
                phase = self.phases[-1]
                break
            phase = self.phases[self.index]
        self.steps_in_phase += 1
        scene = self.scene
        base = scene.base_rot()
        pos_err = base.inv().apply(phase.target(scene) - scene.eef_pos())
        target_rot = self._tilt * Rotation.from_euler("z", self._yaw) * DOWN
        rot_err = base.inv().apply((target_rot * scene.eef_rot().inv()).as_rotvec())
        action = np.zeros(7)
        self._integral = np.clip(self._integral + pos_err, -0.5 / self.integral_gain, 0.5 / self.integral_gain)
        action[:3] = np.clip(pos_err * self.gain * phase.speed + self._integral * self.integral_gain, -1.0, 1.0)
        action[3:6] = np.clip(rot_err / ROT_SCALE * 0.5, -1.0, 1.0)
        action[:6] += self.rng.normal(0.0, self.action_noise, 6)
        action[6] = phase.gripper
        limit = scene.profile.open_limit
        if phase.gripper == OPEN and limit is not None and scene.finger_position() >= limit:
            action[6] = 0.0  # hold the fingers where they are
        return np.clip(action, -1.0, 1.0)


# --- tasks --------------------------------------------------------------------------------------


def _grasp_and_carry(scene, grasp_point, place_point, rng, *, hover, carry_height, release_height, place_tol,
                     width):
    """Shared pick-and-place skeleton: hover over the object, descend, close, lift, carry over
    the place point, lower, open, retreat.

    ``width``: the object's horizontal size. Where the open fingers leave little room around it
    (Sawyer's Rethink gripper opens 5.9 cm, the can is 5 cm wide), the hover gate is as tight as
    that room, and the descent slower: a pad landing on the rim pushes the object away."""
    profile = scene.profile
    room = (profile.opening - width) / 2
    hover_tol = float(np.clip(room / 1.5, 0.003, 0.008))  # a third of the room left as margin
    descend_speed, descend_timeout = (0.6, 50) if hover_tol >= 0.008 else (0.4, 80)
    offset = np.append(rng.uniform(-0.004, 0.004, 2), 0.0)
    grasp = lambda s: grasp_point(s) + offset - [0, 0, profile.grasp_depth]
    above_object = lambda s: grasp(s) + [0, 0, hover]
    holding = {}

    def lift_target(s):
        return holding.setdefault("lift", np.append(s.eef_pos()[:2], carry_height(s)))

    def carry_target(s):
        return np.append(place_point(s)[:2], carry_height(s))

    def lower_target(s):
        return np.append(place_point(s)[:2], release_height(s))

    def retreat_target(s):
        return holding.setdefault("retreat", s.eef_pos() + [0, 0, 0.08])

    return [
        Phase("hover", above_object, OPEN, above(hover_tol, 0.03 if hover_tol >= 0.008 else 0.02),
              timeout=150 if hover_tol >= 0.008 else 200),
        Phase("descend", grasp, OPEN, reached(0.006), timeout=descend_timeout, speed=descend_speed),
        Phase("close", grasp, CLOSE, wait(profile.close_steps), timeout=40),
        Phase("lift", lift_target, CLOSE, reached(0.02), timeout=60),
        Phase("carry", carry_target, CLOSE, reached(place_tol), timeout=100),
        Phase("lower", lower_target, CLOSE, reached(0.01), timeout=50, speed=0.6),
        Phase("release", lower_target, OPEN, wait(profile.open_steps), timeout=30),
        Phase("retreat", retreat_target, OPEN, reached(0.02), timeout=30),
    ]


def lift(env, scene: Scene, rng: np.random.Generator) -> Demonstrator:
    cube = env.cube
    body = cube.root_body
    hover = rng.uniform(0.06, 0.10)
    height = rng.uniform(0.12, 0.16)
    profile = scene.profile
    offset = np.append(rng.uniform(-0.004, 0.004, 2), 0.0)
    grasp = lambda s: s.body_pos(body) + offset - [0, 0, profile.grasp_depth]
    start = {}

    def lift_target(s):
        return start.setdefault("lift", s.eef_pos() + [0, 0, height])

    phases = [
        Phase("hover", lambda s: grasp(s) + [0, 0, hover], OPEN, above(0.008, 0.03), timeout=150),
        Phase("descend", grasp, OPEN, reached(0.006), timeout=50, speed=0.6),
        Phase("close", grasp, CLOSE, wait(profile.close_steps), timeout=40),
        Phase("lift", lift_target, CLOSE, reached(0.02), timeout=80, speed=0.6),
        Phase("hold", lift_target, CLOSE, wait(5), timeout=10),
    ]
    return Demonstrator(scene, phases, yaw=lambda s: _cube_yaw(s, body), rng=rng, gain=10.0 * rng.uniform(0.85, 1.15))


def stack(env, scene: Scene, rng: np.random.Generator) -> Demonstrator:
    a, b = env.cubeA.root_body, env.cubeB.root_body
    half_a = float(env.cubeA.size[2])
    half_b = float(env.cubeB.size[2])
    phases = _grasp_and_carry(
        scene,
        grasp_point=lambda s: s.body_pos(a),
        place_point=lambda s: s.body_pos(b),
        rng=rng,
        hover=rng.uniform(0.06, 0.10),
        carry_height=lambda s: s.body_pos(b)[2] + half_b + 2 * half_a + 0.08,
        release_height=lambda s: s.body_pos(b)[2] + half_b + half_a + 0.012 - scene.profile.grasp_depth,
        place_tol=0.008,
        width=2 * float(env.cubeA.size[0]),
    )
    return Demonstrator(scene, phases, yaw=lambda s: _cube_yaw(s, a), rng=rng, gain=10.0 * rng.uniform(0.85, 1.15))


def pick_place_can(env, scene: Scene, rng: np.random.Generator) -> Demonstrator:
    can = env.objects[env.object_id]
    body = can.root_body
    bin_centre = np.array(env.target_bin_placements[env.object_id])
    bin_top = env.bin2_pos[2]
    place_jitter = rng.uniform(-0.02, 0.02, 2)
    phases = _grasp_and_carry(
        scene,
        grasp_point=lambda s: s.body_pos(body) + [0, 0, 0.01],
        place_point=lambda s: np.append(bin_centre[:2] + place_jitter, 0.0),
        rng=rng,
        hover=rng.uniform(0.08, 0.11),
        carry_height=lambda s: bin_top + 0.25,
        release_height=lambda s: bin_top + 0.12,
        place_tol=0.02,
        width=2 * float(can.horizontal_radius),
    )
    return Demonstrator(scene, phases, yaw=lambda s: s.current_yaw(), rng=rng, gain=10.0 * rng.uniform(0.85, 1.15))


def door(env, scene: Scene, rng: np.random.Generator) -> Demonstrator:
    """Hook the closed fingers into the gap between the lever and the door panel, then pull the
    hook point along the door's arc about the hinge.

    A top-down grasp across the lever's thickness would put the hand's long side (it runs
    along the finger travel) against the panel, so the fingers stay closed, with their travel
    parallel to the door, and push the lever from behind. This needs the fixed-handle door
    (``use_latch=False``): a latched lever would have to be turned first.
    """
    handle_site = env.door.important_sites["handle"]
    hinge_joint = env.sim.model.joint_name2id(env.door.joints[0])
    hinge_addr = env.hinge_qpos_addr
    door_body = env.door.door_body

    def door_axis(s, local):
        return s.body_rot(door_body).apply(local)

    # door-local -y points from the panel towards the robot; the lever's centre line is 0.10
    # in front of the panel centre, its back face 0.085, the panel face 0.02: hook 4 cm behind
    # the lever's centre line, nearer the lever, where a sluggish arm's overshoot does not
    # put the fingers on the panel
    gap = rng.uniform(0.036, 0.044)
    inset = rng.uniform(0.0, 0.03)  # along the lever, towards its pivot
    hover = rng.uniform(0.07, 0.10)

    def hook(s):
        return s.site_pos(handle_site) + door_axis(s, [-inset, gap, -0.005])

    memo = {}

    def pull_target(s):
        # the hook point of the door as it is now, swung a little further about the hinge
        hinge_pos = np.array(s.data.xanchor[hinge_joint])
        axis = np.array(s.data.xaxis[hinge_joint])
        rel = hook(s) - hinge_pos
        sign = memo.setdefault("sign", _opening_sign(rel, axis, door_axis(s, [0.0, -1.0, 0.0])))
        return hinge_pos + Rotation.from_rotvec(axis * sign * 0.2).apply(rel)

    # Lean the wrist back towards the robot about the lever's axis: hanging straight down into
    # the gap, long wrists (UR5e, Sawyer) hit the top of the door before the fingers get there.
    lean = rng.uniform(0.35, 0.45)

    def tilt(s):
        towards_robot = door_axis(s, [0.0, -1.0, 0.0])
        axis = np.cross([0.0, 0.0, 1.0], towards_robot)
        return axis / np.linalg.norm(axis) * lean

    phases = [
        Phase("hover", lambda s: hook(s) + [0, 0, hover], CLOSE, above(0.008, 0.03), timeout=150),
        Phase("descend", hook, CLOSE, reached(0.008), timeout=50, speed=0.6),
        Phase("pull", pull_target, CLOSE, lambda s, target, n: s.data.qpos[hinge_addr] > 0.34, timeout=200, speed=0.7),
    ]
    lever = lambda s: door_axis(s, [1.0, 0.0, 0.0])
    return Demonstrator(
        scene,
        phases,
        yaw=lambda s: s.yaw_for_closing_along(lever(s), np.pi),
        rng=rng,
        gain=10.0 * rng.uniform(0.85, 1.15),
        tilt=tilt,
    )


def _opening_sign(rel: np.ndarray, axis: np.ndarray, normal: np.ndarray) -> float:
    """+1 or -1: the rotation about the hinge that moves the handle towards ``normal``."""
    velocity = np.cross(axis, rel)
    return 1.0 if float(velocity @ normal) > 0 else -1.0


def _cube_yaw(scene: Scene, body: str) -> float:
    """Yaw that puts the fingers square to the cube's faces (cubes repeat every 90 degrees)."""
    face = scene.body_rot(body).apply([1.0, 0.0, 0.0])
    return scene.yaw_for_closing_along(face, np.pi / 2)


DEMONSTRATORS = {"Lift": lift, "Stack": stack, "PickPlaceCan": pick_place_can, "Door": door}


def demonstrator(task: str, env, rng: np.random.Generator) -> Demonstrator:
    return DEMONSTRATORS[task](env, Scene(env), rng)
