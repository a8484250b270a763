"""The Task contract: what a robot is and what it must do, independent of any engine.

A task never touches engine arrays: it reads a :class:`~softproxy_bench.simulation.Simulation`
through its named accessors (``skeleton_points()``, ``object_pose("cube")``).

The ``check_*`` functions validate a task's keywords in its constructor: a value of the
wrong type raises TypeError, one out of range ValueError; both messages name the keyword,
the value given and what is valid.
"""

from __future__ import annotations

import abc
import inspect
import math
from numbers import Integral, Real
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from softproxy_bench.design import RobotDesign, Scene
from softproxy_bench.simulation import Fidelity, Simulation

__all__ = [
    "FRICTION_MAX",
    "VALIDATION_SEED",
    "Task",
    "check_flag",
    "check_integer",
    "check_interval",
    "check_number",
]

# Largest Coulomb coefficient a task takes. Real material pairs rarely exceed 1–2 (rubber
# or silicone on dry, rough ground), and the MuJoCo proxy's contacts soften as μ grows:
# under random actions (5 seeds) the Multigait's neutral fibre sinks under the floor by
# 1.1 mm at μ = 2, 5 mm at 3 and 84 mm at 10, the Trunk's cube by up to 3 mm at 2, 80 mm
# at 5 and through the floor at 10. (pybullet and the FEM held at 10.)
FRICTION_MAX = 2.0
# Seed of a calibration's held-out trajectory (:meth:`Task.validation_actions`), apart from
# the evaluation seeds (10 000 on) and the fuzzer's (0, 1).
VALIDATION_SEED = 12345


def _why(why: str) -> str:
    return f" ({why})" if why else ""


def _is_real(value: object) -> bool:
    """Whether ``value`` is a real number (a bool is not one)."""
    return isinstance(value, Real) and not isinstance(value, bool)


def check_number(
    name: str,
    value: object,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    unit: str = "",
    why: str = "",
) -> float:
    """``value`` as a float, finite and in [low, high] (with ``low_open``, low excluded).

    Args:
        unit: the unit that follows the range in the message, e.g. ``" m"``.
        why: what the bounds are, appended to the message in parentheses.

    Raises:
        TypeError: not a real number.
        ValueError: NaN, infinite or out of range.
    """
    opening = "(" if low_open or low == -math.inf else "["
    closing = "]" if high < math.inf else ")"
    what = f"a finite number in {opening}{low:g}, {high:g}{closing}{unit}" + _why(why)
    if not _is_real(value):
        raise TypeError(f"{name} must be {what}, got {value!r} ({type(value).__name__})")
    number = float(value)
    above = low < number if low_open else low <= number
    if not (math.isfinite(number) and above and number <= high):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return number


def check_interval(
    name: str, value: object, low: float, high: float, *, unit: str = "", why: str = ""
) -> tuple[float, float]:
    """``value`` as a pair ``(a, b)`` of finite floats with low <= a <= b <= high;
    ``unit`` and ``why`` as for :func:`check_number`.

    Raises:
        TypeError: not a tuple, list or array of two real numbers.
        ValueError: a NaN or infinite end, a > b, or an end outside [low, high].
    """
    what = f"a pair (a, b) of finite numbers with {low:g} <= a <= b <= {high:g}{unit}"
    what += _why(why)
    pair = isinstance(value, (tuple, list, np.ndarray)) and len(value) == 2
    if not (pair and all(_is_real(end) for end in value)):
        raise TypeError(f"{name} must be {what}, got {value!r}")
    a, b = (float(end) for end in value)
    if not (math.isfinite(a) and math.isfinite(b) and low <= a <= b <= high):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return a, b


def check_integer(name: str, value: object, low: int) -> int:
    """``value`` as an int >= low; TypeError unless an integer (bool is not one),
    ValueError if smaller."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(
            f"{name} must be an integer >= {low}, got {value!r} ({type(value).__name__})"
        )
    if value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def check_flag(name: str, value: object) -> bool:
    """``value`` as a bool; TypeError unless it is one (a Python or numpy bool)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


class Task(abc.ABC):
    """One robot design, its scene and its objective.

    Subclasses set the class attributes and implement the hooks. Keyword arguments of the
    subclass constructor are the environment's tunables (``gymnasium.make(ID, **kwargs)``);
    the constructor validates each with the ``check_*`` functions.

    Attributes:
        robot: robot name, used in the environment IDs ``{robot}-{Proxy|FEM}-v0``.
        control_dt: duration of one environment step, s.
        max_episode_steps: default episode length in environment steps.
        random_start: whether ``reset`` draws the start (goal, object placement) from the
            seed; a task without one always starts the same way.
        characteristic_length: the robot's size that errors are quoted against, m.
        calibration_groups: the proxy parameters calibration fits, as named groups of
            :mod:`~softproxy_bench.params` name patterns (fnmatch) scaled together.
        outcome_key: the ``info`` key, in m, that an episode's outcome is quoted by (its
            value at the episode's end): transfer compares FEM and proxy on it.
        has_success: whether the task has a success state that ends an episode (a task
            without one, such as walking, is quoted by its outcome alone).
        transfer_gain: the transfer's default correction gain Kp toward the FEM's lag.
        transfer_realign_every: the transfer's default env steps between realignments.
        transfer_smoothing: the transfer's default low-pass factor α ∈ (0, 1] on the
            inverse model's actuation, u ← u + α (u_QP − u) per FEM step (1: none).
    """

    robot: ClassVar[str]
    control_dt: ClassVar[float]
    max_episode_steps: ClassVar[int]
    random_start: ClassVar[bool] = True
    characteristic_length: ClassVar[float]
    calibration_groups: ClassVar[dict[str, tuple[str, ...]]] = {}
    outcome_key: ClassVar[str]
    has_success: ClassVar[bool] = True
    transfer_gain: ClassVar[float] = 0.3
    transfer_realign_every: ClassVar[int] = 1
    transfer_smoothing: ClassVar[float] = 1.0

    design: RobotDesign
    scene: Scene

    @abc.abstractmethod
    def action_space(self, fidelity: Fidelity) -> gym.spaces.Box:
        """Normalized action space of the given fidelity, values in [-1, 1]."""

    @abc.abstractmethod
    def command(self, action: np.ndarray, fidelity: Fidelity) -> np.ndarray:
        """Map a clipped normalized action to the backend command in SI units."""

    @abc.abstractmethod
    def observation_space(self) -> gym.spaces.Box:
        """The float32 observation space."""

    @abc.abstractmethod
    def reset(self, sim: Simulation, rng: np.random.Generator) -> None:
        """Randomize the start (goal, object placement) on a freshly reset simulation."""

    @abc.abstractmethod
    def observation(self, sim: Simulation) -> np.ndarray:
        """The observation, float32."""

    @abc.abstractmethod
    def reward_terms(self, sim: Simulation) -> dict[str, float]:
        """Named reward terms ``reward_*`` whose sum is the reward."""

    @abc.abstractmethod
    def success(self, sim: Simulation) -> bool:
        """Whether the objective is met (terminates the episode)."""

    def configuration_command(self, action: np.ndarray) -> np.ndarray:
        """The FEM actuation (SI) that realizes a proxy-layout action open-loop: the
        shared configuration command, so one action sequence drives both models."""
        raise NotImplementedError(f"{type(self).__name__} has no configuration command")

    def calibration_actions(self) -> np.ndarray:
        """(T, A) proxy-layout actions, one per env step, of extreme and resting
        configurations that calibration drives both models through."""
        raise NotImplementedError(f"{type(self).__name__} has no calibration trajectory")

    def validation_actions(self) -> np.ndarray:
        """(T, A) proxy-layout actions of the held-out trajectory a calibration is judged
        on: one episode of actions the fit never sees, drawn from ``VALIDATION_SEED``,
        its first half bang-bang (every component ±1), its second half uniform, every
        actuator moving (the Trunk's base included), as a policy and the fuzzer drive
        them."""
        shape = self.action_space("proxy").shape
        rng = np.random.default_rng(VALIDATION_SEED)
        half = self.max_episode_steps // 2
        bang = rng.choice([-1.0, 1.0], (half, *shape))
        uniform = rng.uniform(-1.0, 1.0, (self.max_episode_steps - half, *shape))
        return np.vstack([bang, uniform])

    def params_file(self, backend: str) -> Path:
        """Where this task's calibrated parameters for a proxy backend are shipped:
        ``params/{robot}-{backend}.json`` beside the task's module."""
        return Path(inspect.getfile(type(self))).parent / "params" / f"{self.robot}-{backend}.json"

    def goal_position(self) -> np.ndarray | None:
        """The goal as a point (3,) m for visualization, or None if the task has none."""
        return None

    def info(self, sim: Simulation) -> dict[str, Any]:
        """Task-specific entries of ``info`` (beyond ``sim_time`` and ``is_success``)."""
        return {}
