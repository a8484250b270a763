"""SoftRobotEnv: one Task on one Simulation backend, as a Gymnasium environment."""

from __future__ import annotations

import inspect
import re
from functools import cache
from pathlib import Path
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np

from softproxy_bench import registry
from softproxy_bench.params import apply_params, load_params_file, nominal_params, perturb
from softproxy_bench.render import DEFAULT_HEIGHT, DEFAULT_WIDTH, Renderer
from softproxy_bench.simulation import (
    Fidelity,
    Simulation,
    SimulationDiverged,
    check_time_step,
)
from softproxy_bench.task import Task, check_integer
from softproxy_bench.watchdog import Watchdog

__all__ = ["RegisteredEnv", "SoftRobotEnv", "id_class"]


class SoftRobotEnv(gym.Env):
    """A soft robot task composed with a physics backend.

    Reached through ``gymnasium.make("{Robot}-{Proxy|FEM}-v0", **kwargs)``
    (:class:`RegisteredEnv`: the ID fixes ``task`` and ``fidelity``, the other keywords are
    these); the task's own docstring describes its observation, action and reward, and is
    the docstring of the env so made (``help(env.unwrapped)``, :func:`id_class`).

    Arguments:
        task: task name (entry point of ``softproxy_bench.tasks``) or a Task instance.
        fidelity: ``"proxy"`` or ``"fem"``.
        backend: backend name; None picks the fidelity's default (``mujoco`` for proxies).
            An unknown name raises :class:`~softproxy_bench.registry.BackendNotFound`
            listing the installed ones.
        dt: simulation time step, s; one env step is ``task.control_dt`` long, so it runs
            ``round(control_dt / dt)`` simulation steps.
        backend_options: keywords for the backend's constructor (e.g. a FEM mesh
            ``resolution``).
        command: ``"actuation"`` (default) or ``"configuration"``. A proxy's actions are
            configuration either way; a FEM env with ``"configuration"`` takes the proxy's
            action layout and realizes it open-loop with its actuators
            (``task.configuration_command``), so one action sequence drives both.
        params: proxy parameters (:mod:`~softproxy_bench.params`). None: the task's
            calibrated set for this backend where one is shipped, else the design's own;
            ``"nominal"``: the design's own; a path: a calibration record (JSON); a dict:
            entries set over the default set.
        param_noise: a degraded proxy: each parameter × (1 + level·U(−1, 1)), level in
            [0, 1), drawn once from ``noise_seed``. ``info["params"]`` at reset holds the
            parameters in use, ``info["params_source"]`` where they came from: the
            record's path, ``"nominal"`` (the design's own) or, for a dict,
            ``"given over "`` one of those.
        noise_seed: seed of that draw (an int), required when ``param_noise`` > 0.
        render_mode: None (no rendering) or ``"rgb_array"``: ``render()`` returns the
            current state as an (height, width, 3) uint8 image drawn offscreen in numpy
            (:mod:`~softproxy_bench.render`; no display or GL needed, the same for every
            backend). Another mode raises ValueError. (``gymnasium.make(ID,
            render_mode="human")`` wraps the ``"rgb_array"`` env in Gymnasium's
            HumanRendering, which needs pygame and a display.)
        width, height: the rendered image's size, px.
        **task_kwargs: passed to the task constructor.

    Actions outside [-1, 1] are clipped; a NaN/inf action or one of the wrong shape raises
    ValueError. A simulation that diverges ends the episode with ``truncated=True`` and
    ``info["diverged"] = True`` (and ``info["diverged_reason"]``); the observation returned
    is the last finite one. Divergence is the backend's own report or impossible physics
    (:class:`~softproxy_bench.watchdog.Watchdog`: a body faster than the actuation can
    drive it, a point under the floor or inside an object), checked after every step and
    at reset (an invalid reset state raises ValueError).

    Info keys on every step: ``sim_time`` (s), ``is_success`` (bool), ``diverged`` (bool),
    the task's ``reward_*`` terms (they sum to the reward) and the task's own keys.
    ``env.unwrapped.simulation`` is the running :class:`Simulation`.

    ``metadata["render_fps"]`` is ``1 / task.control_dt``: one frame per env step, so a
    video plays in simulated time.
    """

    # render_fps is the task's: each instance sets it in its own copy of this dict.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        task: str | Task = "trunk",
        fidelity: Fidelity = "proxy",
        backend: str | None = None,
        dt: float = 0.01,
        backend_options: dict[str, Any] | None = None,
        command: Literal["actuation", "configuration"] = "actuation",
        params: dict[str, float] | str | Path | None = None,
        param_noise: float = 0.0,
        noise_seed: int | None = None,
        render_mode: str | None = None,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        **task_kwargs: Any,
    ) -> None:
        # Checked first: a wrong mode must fail before a FEM mesh is built.
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self._image_size = (check_integer("width", width, 1), check_integer("height", height, 1))
        if fidelity not in ("proxy", "fem"):
            raise ValueError(f"fidelity must be 'proxy' or 'fem', got {fidelity!r}")
        if isinstance(task, str):
            task = registry.load_task(task)(**task_kwargs)
        elif task_kwargs:
            raise TypeError(f"task keywords {sorted(task_kwargs)} given with a Task instance")
        check_time_step(dt, task.control_dt, f"one env step, {task.control_dt} s")
        substeps = round(task.control_dt / dt)
        if substeps < 1 or abs(substeps * dt - task.control_dt) > 1e-9:
            raise ValueError(
                f"dt must be > 0 s and divide the env step {task.control_dt} s, got {dt}"
            )
        if command not in ("actuation", "configuration"):
            raise ValueError(f"command must be 'actuation' or 'configuration', got {command!r}")
        self.task = task
        self.fidelity: Fidelity = fidelity
        self.command_mode = command
        self.backend_name = registry.DEFAULT_BACKENDS[fidelity] if backend is None else backend
        backend_cls = registry.load_backend(self.backend_name, fidelity)
        self.params: dict[str, float] | None = None
        self.params_source: str | None = None
        if fidelity == "proxy":
            self.params, self.params_source = self._proxy_params(params, param_noise, noise_seed)
            task.design = apply_params(task.design, self.params)
        elif params is not None or param_noise:
            raise ValueError("params and param_noise apply to proxy environments only")
        if not registry.supports(backend_cls, task.design):
            raise ValueError(
                f"backend {self.backend_name!r} cannot build the {task.design.name} design; "
                f"{fidelity} backends that can: {registry.backend_names(fidelity, task.design)}"
            )
        self.simulation: Simulation = backend_cls(
            task.design, task.scene, dt, **(backend_options or {})
        )
        self.substeps = substeps
        self.watchdog = Watchdog.for_model(task.design, task.scene, task.control_dt)
        self._configuration = command == "configuration" and fidelity == "fem"
        self.action_space = task.action_space("proxy" if self._configuration else fidelity)
        self.observation_space = task.observation_space()
        self._last_obs: np.ndarray | None = None
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / task.control_dt}
        # Built at the first render(): vectorized training makes every worker with
        # render_mode="rgb_array" (SB3's make_vec_env) and never renders.
        self._renderer: Renderer | None = None

    def _proxy_params(
        self, params: dict[str, float] | str | Path | None, level: float, seed: int | None
    ) -> tuple[dict[str, float], str]:
        """The parameter set in use (default, overrides, then the noise draw) and where it
        came from: a record's path, "nominal", or "given over " one of those."""
        chosen = nominal_params(self.task.design)
        shipped = self.task.params_file(self.backend_name)
        if isinstance(params, (str, Path)) and params != "nominal":
            chosen.update(load_params_file(params)["params"])
            source = str(params)
        elif params is None or isinstance(params, dict):
            source = "nominal"
            if shipped.is_file():
                chosen.update(load_params_file(shipped)["params"])
                source = str(shipped)
            if isinstance(params, dict):
                chosen.update(params)
                source = f"given over {source}"
        elif params == "nominal":
            source = "nominal"
        else:
            raise TypeError(f"params must be None, 'nominal', a path or a dict, got {params!r}")
        if level:
            # The draw is made once, here, not at reset: unseeded, two envs reset with the
            # same seed would differ, against Gymnasium's reproducibility contract.
            if seed is None:
                raise ValueError(
                    f"param_noise={level} needs a noise_seed (an int): the parameters are "
                    "drawn once when the env is made, which reset(seed=...) does not reseed"
                )
            chosen = perturb(chosen, level, np.random.default_rng(seed))
        return chosen, source

    def _validate(self, action: Any) -> np.ndarray:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        # An array method rather than np.all, and clip as np.minimum(np.maximum(·)): their
        # Python wrappers cost more than the work on a few numbers, at every step.
        if not np.isfinite(action).all():
            raise ValueError(f"action must be finite, got {action}")
        return np.minimum(np.maximum(action, -1.0), 1.0)

    def _observation_valid(self, obs: np.ndarray) -> bool:
        """``observation_space.contains(obs)`` for the Box every task returns, without the
        generic conversions that made it a tenth of the Python time of a proxy step: the
        dtype must cast to the space's, the shape match and every value lie within the
        bounds; NaN fails both comparisons, so a non-finite value is out of bounds."""
        space = self.observation_space
        return (
            obs.shape == space.shape
            and (obs.dtype == space.dtype or np.can_cast(obs.dtype, space.dtype))
            and bool((obs >= space.low).all() and (obs <= space.high).all())
        )

    def _info(self) -> dict[str, Any]:
        return {
            "sim_time": self.simulation.time,
            "is_success": bool(self.task.success(self.simulation)),
            "diverged": False,
            **self.task.info(self.simulation),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.simulation.reset()
        self.task.reset(self.simulation, self.np_random)
        obs = self.task.observation(self.simulation)
        # The reset state is checked as a step's: an invalid one is the configuration's
        # fault (a goal outside the observation box, an object placed in the floor).
        try:
            self.watchdog.check(self.simulation, self.watchdog.start(self.simulation))
            if not self._observation_valid(obs):
                raise SimulationDiverged("the observation is non-finite or outside its bounds")
        except SimulationDiverged as err:
            raise ValueError(f"the reset state is invalid: {err}") from None
        self._last_obs = obs
        info = self._info()
        if self.params is not None:
            info["params"] = dict(self.params)
            info["params_source"] = self.params_source
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._last_obs is None:
            raise RuntimeError("call reset() before step()")
        action = self._validate(action)
        if self._configuration:
            command = self.task.configuration_command(action)
        else:
            command = self.task.command(action, self.fidelity)
        self.simulation.actuate(command)
        before = self.watchdog.start(self.simulation)
        try:
            self.simulation.step(self.substeps)
            self.watchdog.check(self.simulation, before)
            obs = self.task.observation(self.simulation)
            if not self._observation_valid(obs):
                raise SimulationDiverged("observation became non-finite or left its bounds")
        except SimulationDiverged as err:
            info = {"sim_time": self.simulation.time, "is_success": False, "diverged": True}
            info["diverged_reason"] = str(err)
            return self._last_obs.copy(), 0.0, False, True, info
        terms = self.task.reward_terms(self.simulation)
        info = self._info()
        info.update(terms)
        self._last_obs = obs
        return obs, float(sum(terms.values())), info["is_success"], False, info

    def render(self) -> np.ndarray | None:
        """The current state as an (height, width, 3) uint8 image in ``"rgb_array"``
        mode; without a render mode, None (with Gymnasium's warning). Reads the
        simulation, never changes it."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() was called on an env made with render_mode=None; make it with "
                "render_mode='rgb_array' for frames"
            )
            return None
        if self._renderer is None:
            width, height = self._image_size
            sim = self.simulation
            self._renderer = Renderer(sim.design, sim.scene, width, height)
        return self._renderer.render(self.simulation, self.task.goal_position())

    def close(self) -> None:
        self.simulation.close()


class RegisteredEnv(SoftRobotEnv):
    """The env of a registered ID, ``gymnasium.make(env_id, **kwargs)``: the ID's task on
    the ID's fidelity, the keywords otherwise :class:`SoftRobotEnv`'s.

    An instance's class is the ID's subclass of this one (:func:`id_class`), whose
    docstring is the task's, so ``help(env.unwrapped)`` documents its spaces and rewards.

    Raises:
        ValueError: ``task=`` or ``fidelity=`` given (:func:`~.registry.check_id_keywords`).
    """

    def __new__(cls, env_id: str, **kwargs: Any) -> RegisteredEnv:
        if "_documents" not in cls.__dict__:
            backend = kwargs.get("backend")
            cls = id_class(cls, env_id, backend if isinstance(backend, str) else None)
        return super().__new__(cls)

    def __init__(self, env_id: str, **kwargs: Any) -> None:
        registry.check_id_keywords(env_id, kwargs)
        task_name, fidelity = registry.env_ids()[env_id]
        super().__init__(task_name, fidelity, **kwargs)


def _documentation(env_id: str, backend: Any) -> tuple[type[Task], str] | None:
    """The task class of a registered ID and the line naming its backend(s), or None for
    an ID that is not registered."""
    if env_id in registry.env_ids():
        task_name, fidelity = registry.env_ids()[env_id]
        name = registry.DEFAULT_BACKENDS[fidelity] if backend is None else backend
        model = {"proxy": "the proxy", "fem": "the FEM"}[fidelity]
        line = f"Backend: {name} ({model}; SoftRobotEnv documents the keywords of gymnasium.make)."
    elif env_id in registry.transfer_ids():
        task_name = registry.transfer_ids()[env_id]
        name = registry.DEFAULT_BACKENDS["proxy"] if backend is None else backend
        line = (
            f"Backends: {name} (the proxy) driving {registry.DEFAULT_BACKENDS['fem']} (the "
            "FEM) through the inverse QP; TransferEnv documents the keywords of gymnasium.make."
        )
    else:
        return None
    return registry.load_task(task_name), line


def _remake(base: type, env_id: str, backend: Any) -> Any:
    """An empty instance of ``id_class(base, env_id, backend)`` (pickle fills its state)."""
    return object.__new__(id_class(base, env_id, backend))


def _reduce_ex(self: Any, protocol: Any) -> tuple[Any, ...]:
    """Pickle an instance of a class made by :func:`id_class` as what makes the class
    again, with the state its base pickles."""
    _, _, *state = super(type(self), self).__reduce_ex__(protocol)
    return (_remake, type(self)._documents, *state)


@cache
def id_class(base: type, env_id: str, backend: Any = None) -> type:
    """The class of ``env_id``'s envs on ``backend`` (None: the default): a subclass of
    ``base`` named after the ID, documented with the task's docstring (its Action Space,
    Observation Space and Rewards) followed by a line naming the backend, so that
    ``help(env.unwrapped)`` and ``pydoc`` show them. ``base`` itself for an ID that is not
    registered. Its instances pickle as ``base``'s do."""
    found = _documentation(env_id, backend)
    if found is None:
        return base
    task_cls, line = found
    task_doc = task_cls.__doc__ if task_cls.__doc__ is not None else base.__doc__ or ""
    name = "".join(part[:1].upper() + part[1:] for part in re.findall(r"[0-9A-Za-z]+", env_id))
    namespace = {
        "__doc__": f"{inspect.cleandoc(task_doc)}\n\n{line}\n",
        "__module__": base.__module__,
        "__qualname__": name,
        "__reduce_ex__": _reduce_ex,
        "_documents": (base, env_id, backend),
    }
    return type(name, (base,), namespace)
