"""The Multigait's WalkForward task (SI units; after Shepherd et al., PNAS 2011); the
robot and its scene are in ``tasks/multigait_design.py``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from softproxy_bench.simulation import Fidelity, Simulation
from softproxy_bench.task import FRICTION_MAX, Task, check_flag, check_integer, check_number

from .multigait_design import CAVITIES, LEGS, N_STATE_POINTS, multigait_design, multigait_scene

__all__ = ["GAIT", "WalkForward"]

# The symmetric action groups (``symmetric=True``): group -> its cavities.
GROUPS = {
    "centre": ("centre",),
    "front": ("front_left", "front_right"),
    "rear": ("rear_left", "rear_right"),
}


# The paper's gait as group switches (centre, front, rear): rear on, centre on, centre on,
# front on, rear off, centre off, front off — then rear on again starts the next cycle.
GAIT: tuple[tuple[float, float, float], ...] = (
    (-1.0, -1.0, 1.0),
    (1.0, -1.0, 1.0),
    (1.0, -1.0, 1.0),
    (1.0, 1.0, 1.0),
    (1.0, 1.0, -1.0),
    (-1.0, 1.0, -1.0),
    (-1.0, -1.0, -1.0),
)


class WalkForward(Task):
    """Multigait-{Proxy,FEM}-v0: walk forward (+x) on the floor.

    ## Description
    A flat pneumatic quadruped (0.135 × 0.059 × 0.0063 m, 35 g) lies on the floor with
    friction μ = 0.7. Inflating its centre cavity arches the spine; inflating a leg's
    cavity curls that leg down. A gait of such inflations makes it walk.

    ## Action Space
    ``Box(-1, 1, (3,))``, or ``Box(-1, 1, (5,))`` with ``symmetric=False``:

    | index (symmetric) | index (``symmetric=False``) | group |
    |---|---|---|
    | 0 | 0 | the centre cavity (the spine) |
    | 1 | 1, 2 | the front legs (left, right) |
    | 2 | 3, 4 | the rear legs (left, right) |

    With ``all_or_nothing`` (the default, as the paper learned it) a group is fully on when
    its value is > 0 and off otherwise; without it the level is (a + 1)/2. The level
    ℓ ∈ [0, 1] sets, on the FEM, the target volume growth ℓ · V_max of the group's cavities
    (2.0e-6 m³ centre, 1.5e-6 m³ legs) and, on the proxy, the target pre-curvature
    ℓ · κ_max (toward −z) of the group's beams. Targets are reached at the rate limits (full
    range in 0.3 s).

    ## Observation Space
    ``Box(-10, 10, (63,), float32)``; the state points' centroid is the body centre:

    | index | observation | unit |
    |---|---|---|
    | 0–59 | 20 state points (the design's order), (x, y, z) each, from their centroid | m |
    | 60–62 | the centre's velocity over the last env step (zero after reset) | m/s |

    ## Rewards
    ``reward_forward``: the robot's mass centre's (its barycentre's) displacement along +x
    during the step, m. The mass centre, not the state points' centroid: only external
    forces move it, so without friction it stays put (the centroid moves with the shape —
    a floating FEM body's slow shape modes gave the frictionless gait +0.68 mm a cycle).

    ## Starting State
    At rest, flat on the floor, centred at the origin; deterministic.

    ## Episode End
    No success state (``is_success`` is False); truncated after ``max_episode_steps``
    (default 12 steps of 0.6 s) or on divergence.

    ## Arguments
    | keyword | default | valid | meaning |
    |---|---|---|---|
    | ``all_or_nothing`` | True | bool | binary groups |
    | ``symmetric`` | True | bool | 3 groups instead of 5 cavities |
    | ``friction`` | 0.7 | [0, 2] | body–floor Coulomb coefficient (0: frictionless) |
    | ``n_segments`` | 4 | integer ≥ 1 | proxy segments per leg |

    A value of the wrong type raises TypeError, one outside its range ValueError. Real
    material pairs rarely exceed μ = 2, and beyond it the MuJoCo proxy sinks into the floor
    (5 mm at μ = 3; ``FRICTION_MAX``).

    ## Info
    ``x_position`` (m): the mass centre's x; ``forward_distance`` (m): its x − its x at
    reset.

    ## Version History
    - v0: initial release.
    """

    robot: ClassVar[str] = "Multigait"
    control_dt: ClassVar[float] = 0.6
    max_episode_steps: ClassVar[int] = 12
    random_start: ClassVar[bool] = False
    gait: ClassVar[tuple[tuple[float, float, float], ...]] = GAIT
    characteristic_length: ClassVar[float] = 0.136  # m, the length along x
    outcome_key: ClassVar[str] = "forward_distance"
    has_success: ClassVar[bool] = False  # it walks as far as it can
    # Transfer: no correction gain, the proxy realigned every env step, the actuation
    # low-pass filtered at the authors' 0.3 per FEM step. The authors' Kp 0.5 and
    # realignment every 7 steps walked the FEM far less than open loop: the correction's
    # overshoot bends the legs past the gait; without the filter the one-step QP drives the
    # volumes bang-bang between their windows (leaderboards/transfer.md).
    transfer_gain: ClassVar[float] = 0.0
    transfer_realign_every: ClassVar[int] = 1
    transfer_smoothing: ClassVar[float] = 0.3
    calibration_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "spine_young": ("spine_*.young", "connector_*.young"),
        "leg_young": ("leg_*.young",),
        "centre_kappa": ("spine_*.curvature_max",),
        "leg_kappa": ("leg_*.curvature_max",),
        "damping": ("*.damping_time",),
        "spine_mass": ("spine_*.mass", "connector_*.mass"),
        "leg_mass": ("leg_*.mass",),
    }
    # Not friction: μ is the task's argument, the FEM's as much as the proxy's (the
    # calibration trajectory does not tell it apart: fitting it moved the error by 1 %),
    # and a record that held it would override ``friction=`` (μ = 0 included).

    def __init__(
        self,
        all_or_nothing: bool = True,
        symmetric: bool = True,
        friction: float = 0.7,
        n_segments: int = 4,
    ) -> None:
        self.all_or_nothing = check_flag("all_or_nothing", all_or_nothing)
        self.symmetric = check_flag("symmetric", symmetric)
        friction = check_number(
            "friction", friction, 0.0, FRICTION_MAX, why="the body–floor Coulomb coefficient"
        )
        n_segments = check_integer("n_segments", n_segments, 1)
        self.design = replace(multigait_design(n_segments), friction=friction)
        self.scene = multigait_scene()
        # Proxy DoFs in design order: both spine halves follow the centre cavity.
        self._dof_cavity = np.array([CAVITIES.index(c) for c in ("centre", "centre", *LEGS)])
        self._volume_max = np.array([c.volume_max for c in self.design.cavities])
        # Cavity -> index of the action entry that drives it.
        groups = list(GROUPS) if symmetric else list(CAVITIES)
        members = GROUPS if symmetric else {c: (c,) for c in CAVITIES}
        self._cavity_action = np.array(
            [next(g for g, name in enumerate(groups) if c in members[name]) for c in CAVITIES]
        )
        self._previous: tuple[float, np.ndarray] | None = None
        self._current: tuple[float, np.ndarray] | None = None
        self._x_start = 0.0

    # Spaces and commands ---------------------------------------------------------------
    def action_space(self, fidelity: Fidelity) -> gym.spaces.Box:
        n = 3 if self.symmetric else len(CAVITIES)
        return gym.spaces.Box(-1.0, 1.0, (n,), dtype=np.float32)

    def observation_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(-10.0, 10.0, (3 * N_STATE_POINTS + 3,), dtype=np.float32)

    def levels(self, action: np.ndarray) -> np.ndarray:
        """(5,) inflation level in [0, 1] of each cavity (CAVITIES order) for an action."""
        values = np.asarray(action, dtype=float)[self._cavity_action]
        return (values > 0).astype(float) if self.all_or_nothing else (values + 1.0) / 2.0

    def command(self, action: np.ndarray, fidelity: Fidelity) -> np.ndarray:
        levels = self.levels(action)
        if fidelity == "proxy":
            kappa_max = np.array([dof.curvature_max for _, dof in self.design.bending_dofs])
            return levels[self._dof_cavity] * kappa_max
        return levels * self._volume_max

    def configuration_command(self, action: np.ndarray) -> np.ndarray:
        """The same groups' cavity volumes: the FEM's actuation already is configuration."""
        return self.command(action, "fem")

    def calibration_actions(self) -> np.ndarray:
        """Rest, each group alone, pairs, all on, and back to rest: two env steps each
        (the first reaches the target in 0.3 s, the second holds it); then one cycle of
        the gait, one env step per switch as the task plays it (the transitions between
        loaded poses and the forward slip that walking is made of; with ``symmetric=False``
        each cavity of a group takes the group's value). 25 env steps, 50 snapshots, 10
        of them for the fit."""
        n = 3 if self.symmetric else len(CAVITIES)
        on = np.eye(n) * 2.0 - 1.0
        poses = [-np.ones(n), *on]
        poses += [np.maximum(on[i], on[j]) for i in range(n) for j in range(i + 1, n)]
        poses += [np.ones(n), -np.ones(n)]
        gait = np.array(self.gait)
        if not self.symmetric:  # (centre, front, rear) -> (centre, fl, fr, rl, rr)
            gait = gait[:, [0, 1, 1, 2, 2]]
        return np.vstack([np.repeat(np.array(poses), 2, axis=0), gait])

    # Episode -----------------------------------------------------------------------------
    def _track(self, sim: Simulation) -> None:
        """Keep the centre and the mass centre's x at this and the previous time."""
        if self._current is None or sim.time != self._current[0]:
            self._previous = self._current
            self._current = (
                sim.time,
                sim.skeleton_points().mean(axis=0),
                float(sim.mass_centre()[0]),
            )

    def reset(self, sim: Simulation, rng: np.random.Generator) -> None:
        self._previous = self._current = None
        self._track(sim)
        self._previous = self._current
        self._x_start = self._current[2]

    def _velocity(self) -> np.ndarray:
        (t0, c0, _), (t1, c1, _) = self._previous, self._current
        return np.zeros(3) if t1 == t0 else (c1 - c0) / (t1 - t0)

    def observation(self, sim: Simulation) -> np.ndarray:
        self._track(sim)
        points = sim.skeleton_points()
        return np.concatenate([(points - self._current[1]).ravel(), self._velocity()]).astype(
            np.float32
        )

    def reward_terms(self, sim: Simulation) -> dict[str, float]:
        self._track(sim)
        return {"reward_forward": self._current[2] - self._previous[2]}

    def success(self, sim: Simulation) -> bool:
        return False

    def info(self, sim: Simulation) -> dict[str, Any]:
        self._track(sim)
        x = self._current[2]
        return {"x_position": x, "forward_distance": x - self._x_start}
