"""One scripted attempt: seed, reset, run the state machine, judge success.

robosuite draws object placements and the robot's initial joint noise from numpy's global
generator, so seeding it right before ``reset`` fixes the start state; the demonstrator's own
noise comes from a separate generator with the same seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uniskill_data.robosuite.scripted import demonstrator

StepHook = Callable[[dict, np.ndarray], None]  # (observation before the action, action)


@dataclass
class Attempt:
    seed: int
    success: bool
    steps: int
    phases: list[str]
    initial_state: np.ndarray  # MjSim flattened state right after reset
    final_state: np.ndarray  # and after the last action
    actions: list[np.ndarray] = field(default_factory=list)


def reset(env, seed: int) -> dict:
    np.random.seed(seed)
    return env.reset()


def restore(env, state: np.ndarray) -> None:
    """Set the MuJoCo state and clear what the state vector leaves out but the next step reads:
    the solver's warm start and the controls left by an earlier attempt. Recording and replay
    both start this way, so they run bit-identical physics."""
    data = env.sim.data
    env.sim.set_state_from_flattened(state)
    data.qacc_warmstart[:] = 0.0
    data.ctrl[:] = 0.0
    data.qfrc_applied[:] = 0.0
    data.xfrc_applied[:] = 0.0
    env.sim.forward()


def run_attempt(env, task: str, seed: int, max_steps: int, on_step: StepHook | None = None) -> Attempt:
    obs = reset(env, seed)
    initial_state = np.array(env.sim.get_state().flatten())
    restore(env, initial_state)
    demo = demonstrator(task, env, np.random.default_rng(seed))
    actions: list[np.ndarray] = []
    while len(actions) < max_steps:
        # float32, the dtype the dataset stores, so a replay sends exactly the same numbers
        action = demo.act().astype(np.float32).astype(np.float64)
        if demo.done:
            break
        if on_step is not None:
            on_step(obs, action)
        obs, _, _, _ = env.step(action)
        actions.append(action)
    success = bool(env._check_success())
    final_state = np.array(env.sim.get_state().flatten())
    return Attempt(seed, success, len(actions), demo.history, initial_state, final_state, actions)


@dataclass(frozen=True)
class Replay:
    success: bool
    reset_drift: float  # max |seeded reset state - recorded initial state|
    final_drift: float  # max |state after the replayed actions - recorded final state|; 0 = deterministic


def replay_actions(env, seed: int, initial_state: np.ndarray, final_state: np.ndarray, actions: np.ndarray) -> Replay:
    """Re-simulate ``actions`` from the recorded start: seeded reset, then the recorded MuJoCo
    state is restored (a seeded reset alone can differ in the last digits of an object's
    resting height, depending on how many resets the environment has done)."""
    reset(env, seed)
    state = np.array(env.sim.get_state().flatten())
    if state.shape != initial_state.shape:
        return Replay(False, float("inf"), float("inf"))
    reset_drift = float(np.max(np.abs(state - initial_state)))
    restore(env, initial_state)
    for action in actions:
        env.step(np.asarray(action, dtype=np.float64))
    final_drift = float(np.max(np.abs(np.array(env.sim.get_state().flatten()) - final_state)))
    return Replay(bool(env._check_success()), reset_drift, final_drift)
