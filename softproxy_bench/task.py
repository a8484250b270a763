"""The Task contract: what a robot is and what it must do, independent of any engine.

A task never touches engine arrays: it reads a :class:`~softproxy_bench.simulation.Simulation`
through its named accessors (``skeleton_points()``, ``object_pose("cube")``).
"""

from __future__ import annotations

import abc
import inspect
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from softproxy_bench.design import RobotDesign, Scene
from softproxy_bench.simulation import Fidelity, Simulation

__all__ = ["Task"]


class Task(abc.ABC):
    """One robot design, its scene and its objective.

    Subclasses set the class attributes and implement the hooks. Keyword arguments of the
    subclass constructor are the environment's tunables (``gymnasium.make(ID, **kwargs)``).

    Attributes:
        robot: robot name, used in the environment IDs ``{robot}-{Proxy|FEM}-v0``.
        control_dt: duration of one environment step, s.
        max_episode_steps: default episode length in environment steps.
        random_start: whether ``reset`` draws the start (goal, object placement) from the
            seed; a task without one always starts the same way.
        characteristic_length: the robot's size that errors are quoted against, m.
        calibration_groups: the proxy parameters calibration fits, as named groups of
            :mod:`~softproxy_bench.params` name patterns (fnmatch) scaled together.
    """

    robot: ClassVar[str]
    control_dt: ClassVar[float]
    max_episode_steps: ClassVar[int]
    random_start: ClassVar[bool] = True
    characteristic_length: ClassVar[float]
    calibration_groups: ClassVar[dict[str, tuple[str, ...]]] = {}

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
