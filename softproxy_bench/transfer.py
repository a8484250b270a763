"""Transfer: a proxy's strategy drives the FEM through the closed-loop inverse QP.

:class:`TransferEnv` runs a proxy env and its task's FEM env in lockstep, dt by dt. The
policy acts on the proxy exactly as it learned to; at every FEM step the proxy's skeleton
state points, corrected by the gain Kp toward where the FEM lags, are the effector targets
of the FEM's inverse QP (:mod:`softproxy_bench.inverse`):

    target = p_proxy + Kp (p_proxy − p_FEM)

The QP sets the FEM's actuators that it models (the Trunk's cables, the Multigait's
cavity volumes); a prescribed one, the Trunk's base slide (kinematic on both models),
takes the proxy's command as it is. Every ``realign_every`` env steps the proxy is
realigned onto the FEM: its objects are moved onto the FEM's, and a floating robot's
skeleton is compared in the proxy's frame translated in x–y onto the FEM's mass centre
(the frame offset is the rigid move; the floating task's observations are its points
relative to their centre, which a translation leaves as they are). Observations come from
the proxy so realigned. Reward, success and the task's ``info`` keys are the FEM's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from softproxy_bench.env import SoftRobotEnv
from softproxy_bench.inverse import QP_SOLVERS, InverseProblem, solve_inverse
from softproxy_bench.render import DEFAULT_HEIGHT, DEFAULT_WIDTH
from softproxy_bench.simulation import SimulationDiverged
from softproxy_bench.task import check_integer, check_number

__all__ = [
    "InverseModel",
    "TransferEnv",
    "closed_loop_episode",
    "open_loop_episode",
    "proxy_episode",
]


@runtime_checkable
class InverseModel(Protocol):
    """An FEM model that can take a step whose actuation an inverse model picks."""

    def step_inverse(self, solve: Any) -> InverseProblem:
        """One step of dt: ``solve(problem)`` returns the actuators' displacements, m."""

    @property
    def actuation(self) -> np.ndarray:
        """The commanded actuation this step, in the model's command layout."""


class TransferEnv(gym.Env):
    """A proxy env whose strategy is carried out on the FEM (module docstring).

    Reached through ``gymnasium.make("{Robot}-Transfer-v0", **kwargs)``.

    Arguments:
        task: task name (entry point of ``softproxy_bench.tasks``).
        backend: the proxy's backend; None for the default (``mujoco``).
        kp: correction gain Kp toward the FEM's lag, ≥ 0; None: the task's
            ``transfer_gain`` (Trunk 0.3, the authors'; Multigait 0, where their 0.5
            overshoots the legs).
        realign_every: env steps between realignments, ≥ 1; None: the task's
            ``transfer_realign_every``.
        smoothing: low-pass factor α ∈ (0, 1] on the QP's actuation, per FEM step:
            u ← u + α (u_QP − u), u the actuators' commanded displacements (1: none);
            None: the task's ``transfer_smoothing`` (Trunk 1, Multigait 0.3).
        epsilon: the QP's effort regularization ε, ≥ 0 (:func:`solve_inverse`).
        solver: the QP solver, one of :data:`~softproxy_bench.inverse.QP_SOLVERS`.
        dt: the time step of both models, s.
        params, param_noise, noise_seed: the proxy's parameters (as ``SoftRobotEnv``).
        fem_options: keywords of the FEM backend (a mesh ``resolution``, say).
        render_mode: None or ``"rgb_array"``: ``render()`` returns the proxy's frame
            (left; where it realigned) beside the FEM's (right), each ``width`` ×
            ``height`` px, drawn as ``SoftRobotEnv`` draws them.
        width, height: each model's frame, px.
        **task_kwargs: passed to both task instances (the same goals for the same seed).

    Info keys: the FEM env's (``is_success``, the task's keys, ``reward_*``), then
    ``proxy_``-prefixed copies of the proxy's task keys, reward terms and success (read
    before realignment), ``tracking_error``
    (mean distance of the FEM's state points to the realigned proxy's at the env step's
    end, m), ``actuation`` (the FEM's commanded actuation at its end, in its command
    layout: the Trunk's cable strokes then the base, m; the cavities' volumes, m³) and
    ``qp_status`` (the worst status over the step's QPs: ``optimal`` < ``relaxed``
    < ``failed``). The QPs' wall time is the attribute ``qp_time`` (the last env step's, s)
    and ``total_qp_time`` (since reset), not an info key: a wall time would make the same
    seed's infos differ, which Gymnasium's determinism check refuses.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}
    _STATUS_ORDER: ClassVar[tuple[str, ...]] = ("optimal", "relaxed", "failed")

    def __init__(
        self,
        task: str = "trunk",
        backend: str | None = None,
        kp: float | None = None,
        realign_every: int | None = None,
        smoothing: float | None = None,
        epsilon: float = 1e-3,
        solver: str = "piqp",
        dt: float = 0.01,
        params: Any = None,
        param_noise: float = 0.0,
        noise_seed: int | None = None,
        fem_options: dict[str, Any] | None = None,
        render_mode: str | None = None,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        **task_kwargs: Any,
    ) -> None:
        self.epsilon = check_number("epsilon", epsilon, low=0.0)
        if solver not in QP_SOLVERS:
            raise ValueError(f"solver must be one of {QP_SOLVERS}, got {solver!r}")
        self.solver = solver
        self.proxy = SoftRobotEnv(
            task,
            "proxy",
            backend=backend,
            dt=dt,
            params=params,
            param_noise=param_noise,
            noise_seed=noise_seed,
            render_mode=render_mode,
            width=width,
            height=height,
            **task_kwargs,
        )
        self.fem = SoftRobotEnv(
            task,
            "fem",
            dt=dt,
            backend_options=fem_options,
            command="configuration",
            render_mode=render_mode,
            width=width,
            height=height,
            **task_kwargs,
        )
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": self.proxy.metadata["render_fps"]}
        if not isinstance(self.fem.simulation, InverseModel):
            raise ValueError(
                f"the {self.fem.task.robot} FEM model ({type(self.fem.simulation).__name__}) "
                f"has no inverse model (step_inverse)"
            )
        task_cls = type(self.proxy.task)
        self.kp = check_number("kp", task_cls.transfer_gain if kp is None else kp, low=0.0)
        self.realign_every = check_integer(
            "realign_every",
            task_cls.transfer_realign_every if realign_every is None else realign_every,
            1,
        )
        self.smoothing = check_number(
            "smoothing",
            task_cls.transfer_smoothing if smoothing is None else smoothing,
            low=0.0,
            high=1.0,
            low_open=True,
        )
        self._floating = self.proxy.task.design.floating
        self._offset = np.zeros(3)  # m: the realigned proxy frame's translation
        self.action_space = self.proxy.action_space
        self.observation_space = self.proxy.observation_space
        self._steps = 0
        self.qp_time = self.total_qp_time = 0.0

    @property
    def task(self):
        """The proxy's task instance (the one a policy's observations come from)."""
        return self.proxy.task

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, proxy_info = self.proxy.reset(seed=seed, options=options)
        _, info = self.fem.reset(seed=seed, options=options)
        self._steps = 0
        self._offset = np.zeros(3)
        self.qp_time = self.total_qp_time = 0.0
        return obs, self._merge(info, proxy_info)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        proxy, fem = self.proxy, self.fem
        if proxy._last_obs is None:
            raise RuntimeError("call reset() before step()")
        action = proxy._validate(action)
        proxy.simulation.actuate(proxy.task.command(action, "proxy"))
        # A prescribed actuator (the Trunk's base) follows the proxy's; the QP sets the rest.
        fem.simulation.actuate(fem.task.configuration_command(action))
        before = (proxy.watchdog.start(proxy.simulation), fem.watchdog.start(fem.simulation))
        statuses, qp_time = [], 0.0

        def solve(problem: InverseProblem) -> np.ndarray:
            nonlocal qp_time
            p_proxy = proxy.simulation.skeleton_points() + self._offset
            p_fem = fem.simulation.skeleton_points()
            targets = p_proxy + self.kp * (p_proxy - p_fem)
            solution = solve_inverse(problem, targets, self.solver, self.epsilon)
            statuses.append(solution.status)
            qp_time += solution.solve_time
            held = problem.commanded
            return held + self.smoothing * (solution.displacements - held)

        try:
            for _ in range(proxy.substeps):
                proxy.simulation.step(1)
                fem.simulation.step_inverse(solve)
            proxy.watchdog.check(proxy.simulation, before[0])
            fem.watchdog.check(fem.simulation, before[1])
        except SimulationDiverged as err:
            info = {"sim_time": fem.simulation.time, "is_success": False, "diverged": True}
            info["diverged_reason"] = str(err)
            return proxy._last_obs.copy(), 0.0, False, True, info
        # The proxy's own outcome is read before realignment moves its objects onto the FEM's.
        proxy_info = {**proxy._info(), **proxy.task.reward_terms(proxy.simulation)}
        self._steps += 1
        if self._steps % self.realign_every == 0:
            for obj in proxy.task.scene.objects:
                proxy.simulation.set_object_pose(obj.name, fem.simulation.object_pose(obj.name))
            if self._floating:
                shift = fem.simulation.mass_centre() - proxy.simulation.mass_centre()
                self._offset[:2] = shift[:2]
        obs = proxy.task.observation(proxy.simulation)
        if not proxy._observation_valid(obs):
            info = {"sim_time": fem.simulation.time, "is_success": False, "diverged": True}
            info["diverged_reason"] = "the observation became non-finite or left its bounds"
            return proxy._last_obs.copy(), 0.0, False, True, info
        terms = fem.task.reward_terms(fem.simulation)
        info = self._merge(fem._info(), proxy_info)
        info.update(terms)
        info["qp_status"] = max(statuses, key=self._STATUS_ORDER.index)
        self.qp_time = qp_time
        self.total_qp_time += qp_time
        proxy._last_obs = obs
        return obs, float(sum(terms.values())), info["is_success"], False, info

    def _merge(self, info: dict[str, Any], proxy_info: dict[str, Any]) -> dict[str, Any]:
        """The FEM's info with the proxy's keys prefixed, the tracking error and actuation."""
        merged = dict(info)
        for key, value in proxy_info.items():
            if key not in ("sim_time", "diverged", "params"):
                merged[f"proxy_{key}"] = value
        gap = (
            self.fem.simulation.skeleton_points()
            - self.proxy.simulation.skeleton_points()
            - self._offset
        )
        merged["tracking_error"] = float(np.linalg.norm(gap, axis=1).mean())
        merged["actuation"] = self.fem.simulation.actuation
        return merged

    def render(self) -> np.ndarray | None:
        """The proxy's frame beside the FEM's, (height, 2·width, 3) uint8, in
        ``"rgb_array"`` mode; None without a render mode (with Gymnasium's warning)."""
        if self.render_mode is None:
            return self.fem.render()
        return np.concatenate([self.proxy.render(), self.fem.render()], axis=1)

    def close(self) -> None:
        self.proxy.close()
        self.fem.close()


def _run(
    env: gym.Env, policy: Any, seed: int, on_step: Callable | None = None
) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
    """One episode of ``policy`` on ``env`` from reset ``seed``: its actions and infos;
    ``on_step(env, info)`` is called after the reset (info of the reset) and every step."""
    obs, info = env.reset(seed=seed)
    if on_step is not None:
        on_step(env, info)
    if hasattr(policy, "reset"):
        policy.reset(seed)
    actions, infos, done = [], [], False
    while not done:
        action = np.asarray(policy(obs), dtype=np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        infos.append(info)
        if on_step is not None:
            on_step(env, info)
        done = terminated or truncated
    return actions, infos


def _outcome(env: gym.Env, infos: list[dict[str, Any]]) -> dict[str, Any]:
    """Success, the ``outcome``: the task's ``outcome_key`` at the end, m (NaN where the run
    diverged), and whether it diverged, from an episode's infos on ``env``."""
    task = env.unwrapped.task
    last = infos[-1]
    return {
        "success": bool(last["is_success"]),
        "outcome": float(last.get(task.outcome_key, np.nan)),
        "diverged": bool(last.get("diverged", False)),
        "steps": len(infos),
    }


def proxy_episode(proxy_id: str, policy: Any, seed: int, **kwargs: Any) -> dict[str, Any]:
    """The policy's own episode on the proxy: its outcome and its ``actions``."""
    env = gym.make(proxy_id, **kwargs)
    try:
        actions, infos = _run(env, policy, seed)
    finally:
        env.close()
    return {**_outcome(env, infos), "actions": actions}


def open_loop_episode(fem_id: str, actions: list[np.ndarray], seed: int) -> dict[str, Any]:
    """``actions`` (proxy layout) played open loop on the FEM (``command="configuration"``)."""
    env = gym.make(fem_id, command="configuration")
    try:
        env.reset(seed=seed)
        infos = []
        for action in actions:
            *_, terminated, truncated, info = env.step(action)
            infos.append(info)
            if terminated or truncated:
                break
        return _outcome(env, infos)
    finally:
        env.close()


def closed_loop_episode(
    transfer_id: str, policy: Any, seed: int, on_step: Callable | None = None, **kwargs: Any
) -> dict[str, Any]:
    """The policy through the transfer env: its outcome, the mean ``tracking_error`` (m),
    the QPs' total time (s), the FEM steps taken and the env steps by worst QP status.
    ``on_step(env, info)`` sees the reset and every step (a recorder, say)."""
    env = gym.make(transfer_id, **kwargs)
    try:
        _, infos = _run(env, policy, seed, on_step)
        substeps, qp_time = env.unwrapped.proxy.substeps, env.unwrapped.total_qp_time
    finally:
        env.close()
    stepped = [info for info in infos if not info.get("diverged")]
    statuses: dict[str, int] = {}
    for info in stepped:
        statuses[info["qp_status"]] = statuses.get(info["qp_status"], 0) + 1
    tracking = [info["tracking_error"] for info in stepped]
    return {
        **_outcome(env, infos),
        "tracking_error": float(np.mean(tracking)) if tracking else float("nan"),
        "qp_time": qp_time,
        "fem_steps": len(stepped) * substeps,
        "qp_statuses": statuses,
    }
