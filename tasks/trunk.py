"""The Trunk's CubePush task (SI units); the robot, its scene and where they depart from
the authors' are in ``tasks/trunk_design.py``.

Where this task departs from the authors' scene, and why:

- Cube–floor friction defaults to μ = 0.3, not the reference 0.9: the trunk pushes the
  80 mm tall cube about h = 0.055 m above the floor, and a box of width w = 0.04 m tips
  over instead of sliding whenever μ·h > w/2, i.e. for μ > 0.36 (checked on the MuJoCo
  proxy: at μ = 0.9 the cube falls on its side at the first push). ``floor_friction``
  restores 0.9. Trunk–cube friction stays 0.9.
- Proxy envs load the calibrated parameters shipped in ``params/Trunk-{backend}.json``
  (``leaderboards/calibration.md``); ``params="nominal"`` gives the design's values. The
  calibration drives the FEM by ``CubePush.configuration_command`` (constant-curvature
  inverse kinematics of the cables), which uses these nominal κ_max.
- ``d_face`` of the contact reward is measured from the nearest skeleton state point.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from softproxy_bench.simulation import Fidelity, Simulation
from softproxy_bench.task import (
    FRICTION_MAX,
    Task,
    check_flag,
    check_integer,
    check_interval,
    check_number,
)

from .trunk_design import (
    BASE_RANGE,
    CUBE_SIZE,
    FLOOR_Y,
    LENGTH,
    N_STATE_POINTS,
    RADIUS_BASE,
    REACH,
    cable_curvature_map,
    trunk_design,
    trunk_scene,
)

__all__ = ["CubePush"]

# Where goals and cube starts may lie (x–z, m): within REACH of the base's travel, a box
# that holds every point the trunk can push the cube to.
WORKSPACE_X = (BASE_RANGE[0] - REACH, BASE_RANGE[1] + REACH)
WORKSPACE_Z = (-REACH, REACH)
# The cube–floor coefficient starts at ice's, 10× above the last value the proxies take:
# the MuJoCo proxy's nearly frictionless cube–floor contact launches the cube upward
# (random actions, 10 seeds: all at μ = 0, half at 1e-4, none at 1e-3), and pybullet
# divides by √μ (ZeroDivisionError at μ = 0).
FLOOR_FRICTION_MIN = 0.01


def _check_clear_of_trunk(x_range: tuple[float, float], z_range: tuple[float, float]) -> None:
    """ValueError unless every cube start in ``x_range`` × ``z_range`` (m) keeps the cube
    clear of the trunk at rest (one started inside it is pushed out, or flung, at once)."""
    x_low, x_high = -RADIUS_BASE - CUBE_SIZE[0] / 2, LENGTH + CUBE_SIZE[0] / 2
    z_high = RADIUS_BASE + CUBE_SIZE[2] / 2
    if x_range[0] < x_high and x_range[1] > x_low and z_range[0] < z_high and z_range[1] > -z_high:
        raise ValueError(
            f"cube_x_range × cube_z_range must keep the cube clear of the trunk at rest, so "
            f"no start with {x_low:g} < x < {x_high:g} and {-z_high:g} < z < {z_high:g} m, "
            f"got cube_x_range={x_range}, cube_z_range={z_range}"
        )


class CubePush(Task):
    """Trunk-{Proxy,FEM}-v0: push a cube on the floor to a goal with the Trunk.

    ## Description
    A 0.195 m silicone trunk lies horizontal along +x above the floor, its base sliding
    along x in [−0.2, 0] m. A 40 × 80 × 40 mm cube rests on the floor beside it (+z side).
    The trunk must push the cube's centre to a goal on the floor (x–z plane).

    ## Action Space
    Proxy: ``Box(-1, 1, (5,))``; FEM: ``Box(-1, 1, (9,))``. Actions outside [-1, 1] are
    clipped; each maps to a target that the command ramps toward at its rate
    (:class:`~softproxy_bench.simulation.Simulation`).

    | index (proxy) | target | unit |
    |---|---|---|
    | 0 | base half's pre-curvature toward +y, ``a·κ_max`` | 1/m |
    | 1 | base half's pre-curvature toward +z | 1/m |
    | 2 | tip half's pre-curvature toward +y | 1/m |
    | 3 | tip half's pre-curvature toward +z | 1/m |
    | 4 | base position along x, ``low + (a + 1)/2 · (high − low)`` in [−0.2, 0] | m |

    The long cables end at x = 0.184 m, the short ones at 0.091 m.

    | index (FEM) | target | unit |
    |---|---|---|
    | 0–3 | long cables' strokes, sides +y, +z, −y, −z, ``(a + 1)/2 · stroke_max`` | m |
    | 4–7 | short cables' strokes, same sides | m |
    | 8 | base position along x, as the proxy's index 4 | m |

    ## Observation Space
    ``Box(-10, 10, (53,), float32)``, in m:

    | index | observation |
    |---|---|
    | 0–47 | 16 state points spread uniformly along the neutral fibre, base to tip, (x, y, z) each |
    | 48–50 | the cube's centre (x, y, z) |
    | 51–52 | the goal (x, z) on the floor |

    ## Rewards
    Zero-based, so that ending an episode early by success is never a loss. With d the
    cube–goal distance in x–z, d₀ its value at reset and Φ(d) = −min(d, d₀)/d₀:

    - ``reward_distance = Φ(d) − Φ(d_prev)``, the progress of this step; it sums over an
      episode to 1 − min(d_end, d₀)/d₀ ∈ [0, 1]: a cube pushed away (or flung, which
      command noise of a millimetre can do to the 4.2 g cube) scores as if left alone, so
      trying is never worse than not touching it;
    - ``reward_contact = 0.3 (c − c_prev)``, c = min(1, 0.05 m / d_face) with d_face the
      distance from the trunk to the centre of the cube face opposite the goal: a
      potential-based shaping term that rewards moving the trunk up to that face;
    - ``reward_success = success_bonus`` (default 1) on the step that reaches success.

    ## Starting State
    Trunk straight at rest, cube at (0.100, −0.015, 0.045) m (or uniform in
    ``cube_x_range`` × ``cube_z_range`` with ``random_cube_start``), goal uniform in
    ``goal_x_range`` × ``goal_z_range``.

    ## Episode End
    Terminates on success (d < ``success_distance``); truncated by the time limit
    (``max_episode_steps``, default 20 steps of 0.3 s) or on divergence.

    ## Arguments
    | keyword | default | valid | meaning |
    |---|---|---|---|
    | ``goal_x_range`` | (0.130, 0.135) | in [−0.43, 0.23] | goal x range, m |
    | ``goal_z_range`` | (0.030, 0.070) | in [−0.23, 0.23] | goal z range, m |
    | ``random_cube_start`` | False | bool | draw the cube start |
    | ``cube_x_range`` | (0.08, 0.12) | in [−0.43, 0.23] | cube start x range, m |
    | ``cube_z_range`` | (0.04, 0.05) | in [−0.23, 0.23] | cube start z range, m |
    | ``success_distance`` | 0.008 | > 0 | success threshold, m |
    | ``success_bonus`` | 1.0 | ≥ 0 | ``reward_success`` on the step that succeeds |
    | ``floor_friction`` | 0.3 | [0.01, 2] | cube–floor Coulomb coefficient (module docstring) |
    | ``n_segments`` | 7 | integer ≥ 1 | proxy segments per beam |

    Numbers must be finite, a range a pair (low, high) with low ≤ high; a wrong type raises
    TypeError, a value outside its range ValueError. Goals and cube starts lie within the
    trunk's reach, 0.23 m around the base's travel in x–z (its surface reaches 0.200 m from
    the base, the cube's centre 0.028 m beyond that), and a cube start keeps the cube clear
    of the trunk at rest: no centre with −0.033 < x < 0.215 m and |z| < 0.033 m. A negative
    bonus would make success a loss. μ runs from ice's 0.01 (the proxies fail near 0, see
    ``FLOOR_FRICTION_MIN``) to 2 (``FRICTION_MAX``: beyond it the MuJoCo proxy's cube sinks
    into the floor, 80 mm at μ = 5).

    ## Version History
    - v0: initial release. (Before the success bonus, the reward was the dense
      ``0.7 (d₀ − d)/d₀ + 0.3 c`` per step: positive on every step, so terminating on
      success lost the agent its future reward and PPO learned to leave the cube alone.
      Until 2026-12-15 the proxy had 8 segments per half; ``n_segments=8`` restores them.
      Until 2026-12-17 the design's curvature ramps were 0.3 s on both halves, and the
      shipped MuJoCo parameters ramped the base half in 0.06 s.)
    """

    robot: ClassVar[str] = "Trunk"
    control_dt: ClassVar[float] = 0.3
    max_episode_steps: ClassVar[int] = 20
    characteristic_length: ClassVar[float] = LENGTH
    outcome_key: ClassVar[str] = "distance"  # the cube's final distance to its goal
    calibration_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "base_young": ("base_half.young",),
        "tip_young": ("tip_half.young",),
        "base_kappa": ("base_half.dof*.curvature_max",),
        "tip_kappa": ("tip_half.dof*.curvature_max",),
        "base_ramp": ("base_half.dof*.ramp_time",),
        "tip_ramp": ("tip_half.dof*.ramp_time",),
        "damping": ("*.damping_time",),
        "mass": ("*.mass",),
        "friction": ("friction",),
    }

    def __init__(
        self,
        goal_x_range: tuple[float, float] = (0.130, 0.135),
        goal_z_range: tuple[float, float] = (0.030, 0.070),
        random_cube_start: bool = False,
        cube_x_range: tuple[float, float] = (0.08, 0.12),
        cube_z_range: tuple[float, float] = (0.04, 0.05),
        success_distance: float = 0.008,
        success_bonus: float = 1.0,
        floor_friction: float = 0.3,
        n_segments: int = 7,
    ) -> None:
        reach = "the trunk's reach"
        self.goal_x_range = check_interval(
            "goal_x_range", goal_x_range, *WORKSPACE_X, unit=" m", why=reach
        )
        self.goal_z_range = check_interval(
            "goal_z_range", goal_z_range, *WORKSPACE_Z, unit=" m", why=reach
        )
        self.random_cube_start = check_flag("random_cube_start", random_cube_start)
        self.cube_x_range = check_interval(
            "cube_x_range", cube_x_range, *WORKSPACE_X, unit=" m", why=reach
        )
        self.cube_z_range = check_interval(
            "cube_z_range", cube_z_range, *WORKSPACE_Z, unit=" m", why=reach
        )
        _check_clear_of_trunk(self.cube_x_range, self.cube_z_range)
        self.success_distance = check_number(
            "success_distance", success_distance, 0.0, low_open=True, unit=" m"
        )
        self.success_bonus = check_number(
            "success_bonus", success_bonus, 0.0, why="reaching the goal is never a loss"
        )
        floor_friction = check_number(
            "floor_friction",
            floor_friction,
            FLOOR_FRICTION_MIN,
            FRICTION_MAX,
            why="the cube–floor Coulomb coefficient, from ice's to rubber's",
        )
        self.design = trunk_design(check_integer("n_segments", n_segments, 1))
        self.scene = trunk_scene(floor_friction)
        # The configuration command is fixed by the nominal design: an env's calibrated
        # (or noisy) proxy parameters must not change what the FEM is asked to do.
        self._stroke_map = cable_curvature_map(self.design.beams, self.design.cables)
        self._kappa_nominal = np.array([d.curvature_max for _, d in self.design.bending_dofs])
        self.goal = np.array([np.mean(self.goal_x_range), np.mean(self.goal_z_range)])
        self.initial_distance = 1.0
        self._last_potentials = (0.0, 0.0)  # (distance, contact) at the previous step

    # Spaces and commands ---------------------------------------------------------------
    def action_space(self, fidelity: Fidelity) -> gym.spaces.Box:
        n = self.design.n_configuration if fidelity == "proxy" else len(self.design.cables) + 1
        return gym.spaces.Box(-1.0, 1.0, (n,), dtype=np.float32)

    def observation_space(self) -> gym.spaces.Box:
        # Positions stay inside a 10 m box; farther means the simulation diverged.
        return gym.spaces.Box(-10.0, 10.0, (3 * N_STATE_POINTS + 5,), dtype=np.float32)

    def command(self, action: np.ndarray, fidelity: Fidelity) -> np.ndarray:
        low, high = self.design.base.range
        if fidelity == "proxy":
            # In Python floats (the same IEEE products as numpy's): np.append and numpy
            # scalars cost more than the arithmetic on five numbers, at every step.
            *bend, base = action.tolist()
            kappa_max = [dof.curvature_max for _, dof in self.design.bending_dofs]
            command = [a * kappa for a, kappa in zip(bend, kappa_max, strict=True)]
            return np.array([*command, low + (base + 1.0) / 2.0 * (high - low)])
        base = low + (action[-1] + 1.0) / 2.0 * (high - low)
        stroke_max = np.array([cable.stroke_max for cable in self.design.cables])
        return np.append((action[:-1] + 1.0) / 2.0 * stroke_max, base)

    def configuration_command(self, action: np.ndarray) -> np.ndarray:
        """FEM cable strokes and base realizing a proxy-layout action open-loop.

        Constant-curvature inverse kinematics: the commanded pose bends each half with the
        curvature vector κ = a·κ_max (nominal κ_max) in each plane; a cable at offset
        r(x) shortens by κ·r(x) per unit length over the part of each half it spans, so
        its stroke is s = Σ_halves κ·∫ r dx (:func:`cable_curvature_map`). Agonists
        (s > 0) pull that much, clipped to stroke_max; antagonists (s < 0) are paid out
        by |s| (negative strokes of the FEM backend): slack while the body bends toward
        the pose, taut where it reaches it — which is what bends the tip back in an
        S-shape, through the long cable whose base-half part is lengthened. The base
        takes the proxy's own base command.
        """
        action = np.asarray(action, dtype=float)
        stroke_max = np.array([cable.stroke_max for cable in self.design.cables])
        strokes = self._stroke_map @ (action[:-1] * self._kappa_nominal)
        base = self.command(action, "proxy")[-1]
        return np.append(np.clip(strokes, -stroke_max, stroke_max), base)

    def calibration_actions(self) -> np.ndarray:
        """Proxy-layout actions (one per env step) of extreme and resting configurations,
        base held at 0: each bending DoF alone at ±1 and ±0.5, both halves together and
        in S-shapes in each plane, and both planes at once; rest between poses; every
        configuration held two env steps (0.3 s to reach the target, 0.3 s to settle)."""
        b_y, b_z, t_y, t_z = np.eye(4)
        poses = [a * e for e in (b_y, b_z, t_y, t_z) for a in (1.0, -1.0, 0.5, -0.5)]
        for y, z in ((b_y, t_y), (b_z, t_z)):
            poses += [y + z, -(y + z), y - z, z - y]
        poses += [s * (b_y + t_y) + c * (b_z + t_z) for s in (1, -1) for c in (1, -1)]
        rest = np.zeros(4)
        sequence = [rest]
        for pose in poses:
            sequence += [pose, rest]
        configurations = np.repeat(np.array(sequence), 2, axis=0)
        base = np.ones((len(configurations), 1))  # action +1: the base at 0, its rest
        return np.hstack([configurations, base])

    # Episode -----------------------------------------------------------------------------
    def reset(self, sim: Simulation, rng: np.random.Generator) -> None:
        if self.random_cube_start:
            pose = sim.object_pose("cube")
            pose[0] = rng.uniform(*self.cube_x_range)
            pose[2] = rng.uniform(*self.cube_z_range)
            sim.set_object_pose("cube", pose)
        self.goal = np.array([rng.uniform(*self.goal_x_range), rng.uniform(*self.goal_z_range)])
        self.initial_distance = max(self._distance(sim), 1e-6)
        self._last_potentials = self._potentials(sim)[:2]

    def _distance(self, sim: Simulation) -> float:
        return self._goal_distance(sim.object_pose("cube"))

    def _goal_distance(self, pose: np.ndarray) -> float:
        """The cube–goal distance d in x–z, m, for the cube at ``pose``."""
        x, _, z = pose[:3].tolist()
        goal_x, goal_z = self.goal.tolist()
        # np.hypot, not math.hypot: the two round differently in the last bit.
        return float(np.hypot(x - goal_x, z - goal_z))

    def observation(self, sim: Simulation) -> np.ndarray:
        # Cast while concatenating: one array instead of a float64 one and its copy.
        return np.concatenate(
            (sim.skeleton_points().ravel(), sim.object_pose("cube")[:3], self.goal),
            dtype=np.float32,
        )

    def _push_face_centre(self, pose: np.ndarray) -> np.ndarray:
        """Centre of the cube's vertical face whose outward normal points away from the goal."""
        # In Python floats: numpy's overhead on 3-vectors was most of the reward's cost.
        px, py, pz, w, x, y, z = pose.tolist()
        # The cube's body x and z axes (columns of its rotation matrix), i.e. the normals
        # of its vertical faces.
        axis_x = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
        axis_z = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
        goal_x, goal_z = self.goal.tolist()
        to_goal_x, to_goal_z = goal_x - px, goal_z - pz
        size = self.scene.object("cube").size
        # The face whose normal points most away from the goal (the first of equals, in
        # the order +x, +z, −x, −z); a negated normal's alignment is the negated one's.
        along_x = axis_x[0] * to_goal_x + axis_x[2] * to_goal_z
        along_z = axis_z[0] * to_goal_x + axis_z[2] * to_goal_z
        alignments = [along_x, along_z, -along_x, -along_z]
        face = alignments.index(min(alignments))
        normal = (axis_x, axis_z)[face % 2]
        offset = size[0] / 2 if face % 2 == 0 else size[2] / 2
        if face >= 2:
            offset = -offset  # −(e·n) is e·(−n), exactly
        return np.array([px + offset * normal[0], py + offset * normal[1], pz + offset * normal[2]])

    def _potentials(self, sim: Simulation) -> tuple[float, float, float]:
        """(Φ(d), c, d): the distance and contact potentials of the reward (see the class)
        and the distance d itself, from one read of the cube's pose."""
        pose = sim.object_pose("cube")
        d = self._goal_distance(pose)
        gap = sim.skeleton_points() - self._push_face_centre(pose)
        # gap * gap is gap ** 2 (numpy squares by multiplying), and the sum of its columns
        # the rows' sum in the same order without an axis reduction (slower on 16 rows);
        # math.sqrt on a Python float is np.sqrt's correctly rounded root without a numpy
        # scalar.
        gap *= gap
        d_face = math.sqrt(float((gap[:, 0] + gap[:, 1] + gap[:, 2]).min()))
        d0 = self.initial_distance
        return -min(d, d0) / d0, min(1.0, 0.05 / max(d_face, 1e-9)), d

    def reward_terms(self, sim: Simulation) -> dict[str, float]:
        distance, contact, d = self._potentials(sim)
        last_distance, last_contact = self._last_potentials
        self._last_potentials = (distance, contact)
        return {
            "reward_distance": distance - last_distance,
            "reward_contact": 0.3 * (contact - last_contact),
            # The test of success(sim), on the distance already at hand.
            "reward_success": self.success_bonus if d < self.success_distance else 0.0,
        }

    def success(self, sim: Simulation) -> bool:
        return self._distance(sim) < self.success_distance

    def goal_position(self) -> np.ndarray:
        return np.array([self.goal[0], FLOOR_Y, self.goal[1]])

    def info(self, sim: Simulation) -> dict[str, Any]:
        return {"distance": self._distance(sim), "goal": self.goal.copy()}
