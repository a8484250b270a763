"""Scripted baselines: reference scores that need no learning.

- :class:`RandomPolicy` — uniform actions, reseeded per episode (any ID).
- :class:`TrunkPush` — a closed-loop push heuristic for the Trunk CubePush task.

``SCRIPTED`` maps a robot name to its heuristic; the ``scripted`` agent picks the entry for
the environment's robot. The Multigait robot's gait cycle (a fixed periodic sequence of
cavity inflations) is :class:`MultigaitGait`. The heuristics act in the proxy's action
layout: on a FEM ID, make the env with ``command="configuration"``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from softproxy_bench.evaluation import Policy

__all__ = [
    "SCRIPTED",
    "MultigaitGait",
    "RandomAgent",
    "RandomPolicy",
    "ScriptedAgent",
    "TrunkPush",
]


class RandomPolicy:
    """Uniform random actions in the action space; ``reset(seed)`` reseeds it."""

    name = "random"

    def __init__(self, action_space: gym.spaces.Box, seed: int = 0) -> None:
        self.low, self.high = action_space.low, action_space.high
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(np.float32)


def _arc(theta0: float, kappa: float, length: float) -> tuple[float, float, float]:
    """End (Δx, Δz, heading) of a planar constant-curvature arc starting at heading θ0."""
    theta1 = theta0 + kappa * length
    if abs(kappa) < 1e-9:
        return length * np.cos(theta0), length * np.sin(theta0), theta1
    dx = (np.sin(theta1) - np.sin(theta0)) / kappa
    return dx, (np.cos(theta0) - np.cos(theta1)) / kappa, theta1


class TrunkPush:
    """Push the cube to the goal with the Trunk's tip (Trunk CubePush, proxy action layout).

    Reads only the observation: skeleton points (16 × 3, m; the last one is the tip), cube
    centre (3, m) and goal (x, z) (2, m). The trunk stays in the x–z plane: it is bent toward
    +z only, and the tip's pose is found from a planar constant-curvature model of the two
    beam halves (the proxy's shape with no load):

    1. retract the base with the trunk straight, so the tip is behind the cube (−x side);
    2. curl the tip to a stand-off point on the line through the cube centre away from the
       goal, heading along the push direction u = (goal − cube)/|goal − cube|;
    3. push along u in small steps (at most ``max_step``, m, past contact per env step):
       the 4.2 g cube slides on after a fast push, so a long push overshoots.

    The loop closes on the observed cube position every step. The design geometry (half
    lengths, curvature limits, base range) comes from the task's design.
    """

    name = "trunk-push"

    #: Effective contact radius of the tip (capsule radius plus cap), m: measured on the
    #: MuJoCo proxy as the tip-point-to-face distance at first contact.
    contact_radius = 0.008
    standoff = 0.012  # m, gap kept before the push starts
    max_step = 0.004  # m past contact per env step while pushing
    gain = 0.8  # fraction of the remaining distance asked per push step
    #: rad, limit of the push direction from +x. Without it, a cube pushed past the goal's
    #: z turns u toward −z and the tip swings across the cube, flinging it; the value was
    #: chosen on seeds 1000–1099, apart from the held-out goals (``leaderboards/trunk_ppo.md``).
    max_angle: float | None = 0.15

    def __init__(self, env: gym.Env) -> None:
        task = env.unwrapped.task
        design = task.design
        layout = (design.n_configuration,)
        if env.action_space.shape != layout:
            # The FEM's actuation layout (cable strokes) would fail only at the first step.
            raise ValueError(
                f"TrunkPush acts in the proxy's action layout {layout}, this env takes "
                f"{env.action_space.shape}: make a FEM env with command='configuration'"
            )
        self.half = [beam.length for beam in design.beams]
        dofs = design.bending_dofs
        # Command order: base half +y, base half +z, tip half +y, tip half +z, base.
        self.kappa_max_z = [dofs[1][1].curvature_max, dofs[3][1].curvature_max]
        self.base_low, self.base_high = design.base.range
        self.half_size = np.array(task.scene.object("cube").size)[[0, 2]] / 2
        self.n_points = design.n_state_points
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.pushing = False
        self.approach_steps = 0

    def tip_pose(self, k1: float, k2: float) -> tuple[float, float, float]:
        """(x from the base, z, heading) of the tip for curvatures κ1, κ2 toward +z."""
        x1, z1, t1 = _arc(0.0, k1, self.half[0])
        x2, z2, t2 = _arc(t1, k2, self.half[1])
        return x1 + x2, z1 + z2, t2

    def solve(self, z: float, heading: float) -> tuple[float, float, float]:
        """Curvatures (κ1, κ2) putting the tip at height z with the given heading, and the
        tip's x offset from the base. κ2 = heading/ℓ2 − κ1ℓ1/ℓ2; z rises with κ1 (bisection)."""
        l1, l2 = self.half
        lo, hi = -self.kappa_max_z[0], self.kappa_max_z[0]
        for _ in range(40):
            k1 = 0.5 * (lo + hi)
            k2 = (heading - k1 * l1) / l2
            if self.tip_pose(k1, k2)[1] < z:
                lo = k1
            else:
                hi = k1
        k2 = float(np.clip((heading - k1 * l1) / l2, -self.kappa_max_z[1], self.kappa_max_z[1]))
        return k1, k2, self.tip_pose(k1, k2)[0]

    def _action(self, tip_target: np.ndarray, heading: float) -> np.ndarray:
        k1, k2, dx = self.solve(float(tip_target[1]), heading)
        base = np.clip(tip_target[0] - dx, self.base_low, self.base_high)
        a_base = 2 * (base - self.base_low) / (self.base_high - self.base_low) - 1
        return np.array(
            [0.0, k1 / self.kappa_max_z[0], 0.0, k2 / self.kappa_max_z[1], a_base], np.float32
        )

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        points = obs[: 3 * self.n_points].reshape(self.n_points, 3)
        tip = points[-1, [0, 2]]
        cube = obs[3 * self.n_points : 3 * self.n_points + 3][[0, 2]]
        goal = obs[3 * self.n_points + 3 : 3 * self.n_points + 5]
        error = goal - cube
        distance = float(np.linalg.norm(error))
        u = error / max(distance, 1e-9)
        if self.max_angle is not None:
            angle = np.clip(np.arctan2(u[1], u[0]), -self.max_angle, self.max_angle)
            u = np.array([np.cos(angle), np.sin(angle)])
        # Distance from the cube centre to its face along −u (axis-aligned square).
        face = float(np.min(self.half_size / np.maximum(np.abs(u), 1e-9)))
        contact = cube - u * (face + self.contact_radius)
        heading = float(np.arctan2(u[1], u[0]))
        behind = (tip - contact) @ u
        if not self.pushing:
            if tip[0] > cube[0] - self.half_size[0] - 0.005 and behind > -0.02:
                # Step 1: the tip is beside or past the cube: retract straight.
                return np.array([0, 0, 0, 0, -1], np.float32)
            target = contact - u * self.standoff
            # Line up behind the cube first, well clear of its −x face, then close in.
            clear = cube[0] - self.half_size[0] - self.contact_radius - 0.015
            self.approach_steps += 1
            if self.approach_steps == 1:
                return self._action(np.array([min(target[0], clear), target[1]]), heading)
            self.pushing = True
        # Advance along u from where the tip is (an integrator: no contact, no motion),
        # steering the tip back onto the push line through the cube centre.
        step = min(self.gain * distance, self.max_step)
        along = max(behind, -self.standoff) + step
        return self._action(contact + u * along, heading)


class RandomAgent:
    """The ``random`` agent: uniform random actions on any ID."""

    trainable: ClassVar[bool] = False

    @staticmethod
    def policy(env: gym.Env, seed: int = 0, **_: Any) -> RandomPolicy:
        return RandomPolicy(env.action_space, seed)


class MultigaitGait:
    """The task's gait cycle, open loop: one group switch per env step (``task.gait``, as
    (centre, front, rear) ±1), restarted by ``reset``. With ``symmetric=False`` each group's
    value drives both of its cavities."""

    name = "scripted"

    def __init__(self, env: gym.Env) -> None:
        task = env.unwrapped.task
        self.gait = np.asarray(task.gait, dtype=np.float32)
        if env.action_space.shape == (5,):  # (centre, front left, front right, rear l, r)
            self.gait = self.gait[:, [0, 1, 1, 2, 2]]
        self.step = 0

    def reset(self, seed: int | None = None) -> None:
        self.step = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = self.gait[self.step % len(self.gait)]
        self.step += 1
        return action.copy()


#: Robot name → heuristic class taking the env (its task's design gives the geometry).
SCRIPTED: dict[str, type] = {"Trunk": TrunkPush, "Multigait": MultigaitGait}


class ScriptedAgent:
    """The ``scripted`` agent: the robot's hand-written heuristic from :data:`SCRIPTED`."""

    trainable: ClassVar[bool] = False
    #: Its policies act in the proxy's action layout: a FEM env for them is made with
    #: ``command="configuration"`` (the command line does so).
    proxy_layout: ClassVar[bool] = True

    @staticmethod
    def policy(env: gym.Env, seed: int = 0, **_: Any) -> Policy:
        robot = env.unwrapped.task.robot
        if robot not in SCRIPTED:
            raise KeyError(f"no scripted policy for robot {robot!r}; have {sorted(SCRIPTED)}")
        return SCRIPTED[robot](env)
