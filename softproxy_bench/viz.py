"""Rerun recordings of any Simulation: surface mesh, skeleton, objects, goal, rewards.

Entities are logged under a prefix (``proxy/``, ``fem/``) so two simulations of the same
robot can be recorded side by side in one file. Time is the ``sim_time`` timeline (s).

What a recording holds:

- ``/``: view coordinates (static) with the scene's up axis (against gravity);
- ``/floor``: the floor plane as a quad (static);
- ``{prefix}/surface``: the surface mesh, its triangles and colour once (static), its
  vertex positions per frame;
- ``{prefix}/skeleton``, ``{prefix}/{object}``, ``{prefix}/goal``: state points, scene
  objects (size and colour static, pose per frame) and the goal;
- ``{prefix}/scalars/{name}``: rewards and the task's figures, per env step;
- a default blueprint, sent on :meth:`Recorder.close`: one 3D view per prefix side by
  side (and both overlaid when there are two or more), the scalars' time series below.

:meth:`Recorder.follow` logs a frame at physics steps inside ``sim.step(n)`` (every one,
or at a stated rate) through :func:`substep_tap`, which reads the state between the
backend's own steps without changing them: a recorded trajectory is bit-identical to an
unrecorded one. :class:`RecordEpisode` wraps an env to record its first episode that way.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from softproxy_bench.design import Floor, Scene
from softproxy_bench.simulation import Simulation

__all__ = ["RecordEpisode", "Recorder", "frame_interval", "step_scalars", "substep_tap"]

#: Surface colour (RGB) of each prefix; another prefix is grey.
COLOURS = {"proxy": (90, 140, 230), "fem": (235, 150, 50)}
_GREY = (170, 170, 170)
_FLOOR_COLOUR = (200, 200, 200)
_OBJECT_COLOUR = (200, 60, 60)
#: Floor quad half size as a multiple of the robot's largest extent at the first frame.
_FLOOR_SCALE = 4.0


def up_axis(scene: Scene) -> np.ndarray | None:
    """Unit up vector of the scene: against gravity, else the floor's normal; None if it
    has neither."""
    for vector in (-np.asarray(scene.gravity, dtype=float), _floor_normal(scene.floor)):
        if vector is not None and np.linalg.norm(vector) > 0:
            return vector / np.linalg.norm(vector)
    return None


def _floor_normal(floor: Floor | None) -> np.ndarray | None:
    return None if floor is None else np.asarray(floor.normal, dtype=float)


def view_coordinates(up: np.ndarray) -> rr.ViewCoordinates:
    """Right-handed view coordinates whose up is the axis nearest ``up`` (Rerun knows only
    axis-aligned ones)."""
    axis = int(np.argmax(np.abs(up)))
    sign = "UP" if up[axis] > 0 else "DOWN"
    return getattr(rr.ViewCoordinates, f"RIGHT_HAND_{'XYZ'[axis]}_{sign}")


def floor_quad(floor: Floor, centre: np.ndarray, half_size: float) -> np.ndarray:
    """(4, 3) corners, m, of a square of ``half_size`` (m) on the floor plane, centred on
    ``centre``'s projection onto it, counter-clockwise seen from above."""
    normal = np.asarray(floor.normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    centre = centre - np.dot(centre - np.asarray(floor.point, dtype=float), normal) * normal
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    signs = ((-1, -1), (1, -1), (1, 1), (-1, 1))
    return np.array([centre + half_size * (a * u + b * v) for a, b in signs])


def frame_interval(dt: float, rate: float | None) -> int:
    """Physics steps of ``dt`` (s) between frames at ``rate`` (Hz; None: every step)."""
    if rate is None:
        return 1
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"the recording rate must be a number > 0 Hz, got {rate!r}")
    return max(1, round(1.0 / (rate * dt)))


def step_scalars(info: dict[str, Any], reward: float) -> dict[str, float]:
    """The reward and every numeric scalar of a step's ``info`` (bools as 0/1), but its
    ``sim_time`` (the timeline itself)."""
    scalars = {"reward": float(reward)}
    for key, value in info.items():
        if key != "sim_time" and isinstance(value, (int, float, np.integer, np.floating)):
            scalars[key] = float(value)
    return scalars


@contextmanager
def substep_tap(sim: Simulation, on_step: Callable[[float], None]) -> Iterator[bool]:
    """While open, call ``on_step(t)`` at every physics step inside ``sim.step(n)`` with the
    simulation showing its state at sim time ``t`` (s); the dynamics are unchanged.

    A backend's ``step(n)`` is not ``step(1)`` n times (the command ramps are computed per
    call), so a recording must not split the call: the backend's own
    ``tap_physics_steps`` (:class:`~softproxy_bench.simulation.Simulation`) reads the
    state where it passes from one physics step to the next. Yields False (and calls
    nothing) for a backend without one.
    """
    tap = getattr(sim, "tap_physics_steps", None)
    if tap is None:
        yield False
        return
    # A skinned proxy caches its frames until its step ends: drop them around each read,
    # so that the read is fresh and the step's own reads after it are too.
    dropped = getattr(sim, "_frames_changed", lambda: None)

    def fire(t: float) -> None:
        dropped()
        on_step(t)
        dropped()

    untap = tap(fire)
    try:
        yield True
    finally:
        untap()


# Recorder ------------------------------------------------------------------------------


class Recorder:
    """Writes a Rerun recording (``.rrd``) to a file; no viewer needed.

    Args:
        path: output file.
        application_id: Rerun application id shown in the viewer.
    """

    def __init__(self, path: str | Path, application_id: str = "softproxy_bench") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = rr.RecordingStream(application_id)
        self.stream.save(self.path)
        self._scene: Scene | None = None
        #: Prefixes whose static parts are logged, in order.
        self._prefixes: list[str] = []
        self._scalar_prefixes: list[str] = []
        #: Prefixes under :meth:`follow`, and whether their backend is tapped.
        self._following: dict[str, bool] = {}
        self._last_frame: dict[str, float] = {}
        #: Frames (surface meshes) logged per prefix.
        self.frames: dict[str, int] = {}

    def log(
        self,
        sim: Simulation,
        prefix: str = "proxy",
        goal: np.ndarray | None = None,
        scalars: dict[str, float] | None = None,
        time: float | None = None,
    ) -> None:
        """Log the simulation's current state at ``time`` (default: its sim time, s); for a
        prefix under :meth:`follow`, the state only where its backend is not tapped and
        ``time`` is past the last frame.

        Args:
            goal: a goal point (3,) m, drawn as a point.
            scalars: named values (reward terms, tracking error, actuation, …) plotted over
                time under ``{prefix}/scalars``.
        """
        time = sim.time if time is None else time
        tapped = self._following.get(prefix)
        if tapped is None or (not tapped and time > self._last_frame[prefix]):
            self.log_state(sim, prefix, time)
        rec = self.stream
        rec.set_time("sim_time", duration=time)
        if goal is not None:
            rec.log(f"{prefix}/goal", rr.Points3D([goal], radii=0.004, colors=[(0, 200, 0)]))
        for name, value in (scalars or {}).items():
            rec.log(f"{prefix}/scalars/{name}", rr.Scalars(value))
        if scalars and prefix not in self._scalar_prefixes:
            self._scalar_prefixes.append(prefix)

    def log_state(self, sim: Simulation, prefix: str = "proxy", time: float | None = None) -> None:
        """Log the surface's vertex positions, the skeleton and the objects' poses at
        ``time`` (default: the sim time, s); the static parts the first time."""
        self._log_static(sim, prefix)
        rec = self.stream
        time = sim.time if time is None else time
        rec.set_time("sim_time", duration=time)
        rec.log(f"{prefix}/surface", rr.Mesh3D.from_fields(vertex_positions=sim.surface_vertices()))
        points = sim.skeleton_points()
        rec.log(
            f"{prefix}/skeleton",
            rr.LineStrips3D.from_fields(strips=[points]),
            rr.Points3D.from_fields(positions=points),
        )
        for obj in sim.scene.objects:
            pose = sim.object_pose(obj.name)
            w, x, y, z = pose[3:]
            rec.log(
                f"{prefix}/{obj.name}",
                rr.Boxes3D.from_fields(
                    centers=[pose[:3]], quaternions=[rr.Quaternion(xyzw=[x, y, z, w])]
                ),
            )
        self.frames[prefix] = self.frames.get(prefix, 0) + 1
        self._last_frame[prefix] = time

    def _log_static(self, sim: Simulation, prefix: str) -> None:
        """Once per file the scene (up axis, floor), once per prefix what does not move:
        the surface's triangles and colour, the objects' sizes, the points' radii."""
        if self._scene is None:
            self._scene = sim.scene
            self._log_scene(sim)
        if prefix in self._prefixes:
            return
        self._prefixes.append(prefix)
        rec = self.stream
        rec.log(
            f"{prefix}/surface",
            rr.Mesh3D.from_fields(
                triangle_indices=sim.design.surface.faces,
                albedo_factor=COLOURS.get(prefix, _GREY),
            ),
            static=True,
        )
        rec.log(f"{prefix}/skeleton", rr.Points3D.from_fields(radii=0.002), static=True)
        for obj in sim.scene.objects:
            rec.log(
                f"{prefix}/{obj.name}",
                rr.Boxes3D.from_fields(
                    half_sizes=[np.asarray(obj.size) / 2], colors=[_OBJECT_COLOUR]
                ),
                static=True,
            )

    def _log_scene(self, sim: Simulation) -> None:
        """The up axis and the floor, as a quad around the robot's first frame."""
        scene, rec = sim.scene, self.stream
        up = up_axis(scene)
        if up is not None:
            rec.log("/", view_coordinates(up), static=True)
        if scene.floor is not None:
            vertices = sim.surface_vertices()
            extent = float(np.ptp(vertices, axis=0).max())
            corners = floor_quad(scene.floor, vertices.mean(axis=0), _FLOOR_SCALE * extent)
            rec.log(
                "floor",
                rr.Mesh3D(
                    vertex_positions=corners,
                    triangle_indices=[[0, 1, 2], [0, 2, 3]],
                    albedo_factor=_FLOOR_COLOUR,
                ),
                static=True,
            )

    @contextmanager
    def follow(
        self, sim: Simulation, prefix: str = "proxy", rate: float | None = None
    ) -> Iterator[bool]:
        """While open, log the state of ``sim`` under ``prefix`` at physics steps (every
        one, or one every ``1/rate`` s, ``rate`` in Hz) inside its ``step`` calls, from the
        current state on, and the last state on closing. Yields False for a backend that
        :func:`substep_tap` cannot tap: then :meth:`log` logs the state per call.
        """
        every = frame_interval(sim.dt, rate)
        self.log_state(sim, prefix)

        def on_step(t: float) -> None:
            # A frame per ``every`` steps of dt from t = 0; MuJoCo's first callback of a
            # step shows the state the frame before already logged.
            if round(t / sim.dt) % every == 0 and t > self._last_frame[prefix]:
                self.log_state(sim, prefix, t)

        with substep_tap(sim, on_step) as tapped:
            self._following[prefix] = tapped
            try:
                yield tapped
            finally:
                del self._following[prefix]
                if sim.time > self._last_frame[prefix]:
                    self.log_state(sim, prefix)

    def blueprint(self) -> rrb.Blueprint:
        """The default layout: a 3D view per prefix (and an overlay of them all when there
        are several), the floor's grid in each, the scalars' time series below."""
        floor = None if self._scene is None else self._scene.floor
        grid = None
        if floor is not None:
            normal = np.asarray(floor.normal, dtype=float) / np.linalg.norm(floor.normal)
            distance = float(np.dot(normal, floor.point))
            grid = rrb.LineGrid3D(visible=True, plane=rr.components.Plane3D(normal, distance))

        def view(name: str, prefixes: list[str]) -> rrb.Spatial3DView:
            contents = ["+ /floor"]
            for p in prefixes:
                contents += [f"+ /{p}/**", f"- /{p}/scalars/**"]
            return rrb.Spatial3DView(origin="/", contents=contents, name=name, line_grid=grid)

        views = [view(p, [p]) for p in self._prefixes]
        if len(views) > 1:
            views.append(view("overlay", self._prefixes))
        scene: Any = views[0] if len(views) == 1 else rrb.Horizontal(*views)
        if not self._scalar_prefixes:
            return rrb.Blueprint(scene)
        series = rrb.TimeSeriesView(
            origin="/",
            contents=[f"+ /{p}/scalars/**" for p in self._scalar_prefixes],
            name="scalars",
        )
        return rrb.Blueprint(rrb.Vertical(scene, series, row_shares=[3, 1]))

    def close(self) -> None:
        """Send the blueprint (once: it knows every prefix logged by now), flush and close
        the file."""
        if self._prefixes:
            self.stream.send_blueprint(self.blueprint())
        self.stream.flush()
        self.stream.disconnect()


class RecordEpisode(gym.Wrapper):
    """Records an env's first episode: the state at every physics step (or at ``rate``,
    Hz) through :meth:`Recorder.follow`, the goal at reset, and :func:`step_scalars` per
    env step, under ``prefix`` (default: the env's fidelity). Later episodes run
    unrecorded: a second one would restart the ``sim_time`` timeline over the first.
    """

    def __init__(
        self,
        env: gym.Env,
        recorder: Recorder,
        prefix: str | None = None,
        rate: float | None = None,
    ) -> None:
        super().__init__(env)
        frame_interval(env.unwrapped.simulation.dt, rate)  # a bad rate fails before reset
        self.recorder, self.rate = recorder, rate
        self.prefix = env.unwrapped.fidelity if prefix is None else prefix
        self._stack: ExitStack | None = None
        self._recorded = False

    @property
    def recording(self) -> bool:
        """Whether the current episode is being recorded."""
        return self._stack is not None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._stop()
        obs, info = self.env.reset(**kwargs)
        if not self._recorded:
            self._recorded = True
            unwrapped = self.env.unwrapped
            self._stack = ExitStack()
            self._stack.enter_context(
                self.recorder.follow(unwrapped.simulation, self.prefix, self.rate)
            )
            goal = unwrapped.task.goal_position()
            self.recorder.log(unwrapped.simulation, self.prefix, goal)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._stack is not None:
            sim = self.env.unwrapped.simulation
            self.recorder.log(sim, self.prefix, scalars=step_scalars(info, reward))
            if terminated or truncated:
                self._stop()
        return obs, reward, terminated, truncated, info

    def _stop(self) -> None:
        if self._stack is not None:
            self._stack.close()
            self._stack = None

    def close(self) -> None:
        self._stop()
        super().close()
