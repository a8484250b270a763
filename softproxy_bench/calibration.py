"""Calibration of a proxy against the FEM by Bayesian optimization (optuna).

The method of the paper, step 1. Both models are driven open-loop through the task's
calibration trajectory (``task.calibration_actions()``: extreme and resting
configurations) in the robot's scene without its objects: the proxy by its configuration
command, the FEM by the shared configuration command (``task.configuration_command``).
Twice per env step both are snapshotted: the shared surface mesh and the skeleton state
points. The error of a snapshot is the mean distance between corresponding surface
vertices, m; the fit minimizes the mean over the calibration trajectory's snapshots.

The fit is judged on a trajectory it never sees (``task.validation_actions()``: one
episode of bang-bang and uniform random actions from their own seed, every actuator
moving), snapshotted every ``control_dt / VALIDATION_SNAPSHOTS_PER_STEP`` so that it sees
how fast the proxy gets somewhere, not only where it settles.

The search space is one multiplicative scale per parameter group of the task
(``task.calibration_groups``: stiffness per section, curvature limits and their ramp
times, damping, masses, friction), log-uniform in ``SCALE_RANGE`` around the design's
physically derived values.
Optuna's Gaussian-process sampler (or TPE) minimizes the mean optimization error; the FEM
reference is computed once and cached on disk (``SOFTPROXY_CACHE``, default
``~/.cache/softproxy_bench``), keyed by everything that determines it.
"""

from __future__ import annotations

import copy
import datetime
import fnmatch
import hashlib
import os
import pickle
import sys
import time
import warnings
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from softproxy_bench import registry
from softproxy_bench.design import RobotDesign
from softproxy_bench.params import apply_params, load_params_file, nominal_params, save_params_file
from softproxy_bench.simulation import Simulation, SimulationDiverged
from softproxy_bench.task import Task

__all__ = [
    "SCALE_RANGE",
    "CalibrationResult",
    "Trajectory",
    "calibrate",
    "fem_reference",
    "group_names",
    "group_params",
    "load_reference",
    "proxy_errors",
    "proxy_trajectory",
    "record",
    "record_references",
    "reference_digest",
    "reference_file",
    "revalidate",
    "save_reference",
    "snapshot_errors",
    "write",
]

# Search range of each group's scale (low, high); log-uniform. A ramp time scales up from
# the design's, the fastest its actuators drive a DoF: the body may lag its actuators, but
# a proxy faster than them realizes configurations the robot cannot, and flings what it
# touches.
SCALE_RANGE: dict[str, tuple[float, float]] = {
    "young": (0.2, 30.0),
    "kappa": (0.05, 2.0),
    "damping": (0.3, 3.0),
    "mass": (0.5, 2.0),
    "friction": (0.5, 1.5),
    "ramp": (1.0, 4.0),
}
DIVERGED_ERROR = 1.0  # m: the error of a trial whose simulation diverged


@dataclass(frozen=True)
class Trajectory:
    """Snapshots of one model after each env step of a trajectory.

    Attributes:
        times: (K,) simulated times, s.
        surface: (K, M, 3) shared surface vertices, m.
        skeleton: (K, N, 3) skeleton state points, m.
    """

    times: np.ndarray
    surface: np.ndarray
    skeleton: np.ndarray


SNAPSHOTS_PER_STEP = 2  # of the calibration trajectory
VALIDATION_SNAPSHOTS_PER_STEP = 6  # of the held-out trajectory: 0.05 s apart on the Trunk


def record(sim: Simulation, commands: np.ndarray, substeps: int, snapshots: int) -> Trajectory:
    """Reset ``sim``, then per command: actuate and step ``substeps``, snapshotting
    ``snapshots`` times evenly (the last at the end of the env step)."""
    sim.reset()
    times, surface, skeleton = [], [], []
    cuts = np.linspace(0, substeps, snapshots + 1).round().astype(int)
    for command in commands:
        sim.actuate(command)
        for n in np.diff(cuts):
            sim.step(int(n))
            times.append(sim.time)
            surface.append(sim.surface_vertices())
            skeleton.append(sim.skeleton_points())
    return Trajectory(np.array(times), np.array(surface), np.array(skeleton))


def _scene(task: Task):
    """The task's scene without its objects: the robot alone is calibrated."""
    return replace(task.scene, objects=())


def _cache_dir() -> Path:
    return Path(os.environ.get("SOFTPROXY_CACHE", Path.home() / ".cache" / "softproxy_bench"))


def _source_digest(cls: type) -> bytes:
    """Digest of the sources of the loaded modules of the package a backend class lives
    in: a cached reference is recomputed when the code that computed it changes (and not
    when a module of the package that it does not use does)."""
    package = cls.__module__.rpartition(".")[0] or cls.__module__
    digest = hashlib.sha256()
    for name in sorted(sys.modules):
        if name == package or name.startswith(package + "."):
            source = getattr(sys.modules[name], "__file__", None)
            if source and source.endswith(".py"):
                digest.update(name.encode() + Path(source).read_bytes())
    return digest.digest()


def _actions(task: Task, held_out: bool) -> tuple[np.ndarray, int]:
    """The proxy-layout actions of the calibration (or held-out) trajectory, and its
    snapshots per env step."""
    if held_out:
        return np.asarray(task.validation_actions(), float), VALIDATION_SNAPSHOTS_PER_STEP
    return np.asarray(task.calibration_actions(), float), SNAPSHOTS_PER_STEP


def fem_reference(
    task: Task,
    dt: float = 0.01,
    fem_options: dict[str, Any] | None = None,
    cache: bool = True,
    held_out: bool = False,
) -> Trajectory:
    """The FEM's trajectory under the calibration actions (``held_out``: under the
    validation actions), cached on disk."""
    fem_options = dict(fem_options or {})
    actions, snapshots = _actions(task, held_out)
    commands = np.array([task.configuration_command(a) for a in actions])
    fem_cls = registry.load_backend("fem", "fem")
    key = hashlib.sha256(
        pickle.dumps(
            (task.design, _scene(task), dt, sorted(fem_options.items()), commands, snapshots)
        )
        + _source_digest(fem_cls)
    ).hexdigest()[:20]
    path = _cache_dir() / "fem" / f"{task.robot}-{key}.npz"
    if cache and path.is_file():
        with np.load(path) as data:
            return Trajectory(data["times"], data["surface"], data["skeleton"])
    fem = fem_cls(task.design, _scene(task), dt, **fem_options)
    trajectory = record(fem, commands, round(task.control_dt / dt), snapshots)
    fem.close()
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **trajectory.__dict__)
    return trajectory


def snapshot_errors(proxy: Trajectory, reference: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Per snapshot: mean surface-vertex distance and mean skeleton-point distance, m."""
    surface = np.linalg.norm(proxy.surface - reference.surface, axis=2).mean(axis=1)
    skeleton = np.linalg.norm(proxy.skeleton - reference.skeleton, axis=2).mean(axis=1)
    return surface, skeleton


def group_names(nominal: dict[str, float], patterns: tuple[str, ...]) -> list[str]:
    """The parameter names a group's fnmatch patterns match."""
    return [n for n in nominal if any(fnmatch.fnmatchcase(n, p) for p in patterns)]


def group_params(
    nominal: dict[str, float], groups: dict[str, tuple[str, ...]], scales: dict[str, float]
) -> dict[str, float]:
    """The nominal parameters with each group's names (fnmatch patterns) × its scale."""
    params = dict(nominal)
    for group, patterns in groups.items():
        names = group_names(nominal, patterns)
        if not names:
            raise ValueError(f"calibration group {group!r} matches no parameter: {patterns}")
        for name in names:
            params[name] = nominal[name] * scales.get(group, 1.0)
    return params


def proxy_commands(task: Task, design: RobotDesign, actions: np.ndarray) -> np.ndarray:
    """The proxy commands of ``actions`` for a proxy built from ``design``: its own κ_max
    scale the actions, as in an env whose parameters are those."""
    trial = copy.copy(task)
    trial.design = design
    return np.array([trial.command(a, "proxy") for a in actions])


def proxy_trajectory(
    task: Task,
    backend: str | type,
    params: dict[str, float],
    dt: float = 0.01,
    backend_options: dict[str, Any] | None = None,
    held_out: bool = False,
) -> Trajectory:
    """The proxy's trajectory under the calibration actions (``held_out``: the validation
    actions) with ``params`` (any subset of :func:`~softproxy_bench.params.nominal_params`,
    over the nominal design)."""
    backend_cls = registry.load_backend(backend, "proxy") if isinstance(backend, str) else backend
    design = apply_params(task.design, params)
    actions, snapshots = _actions(task, held_out)
    sim = backend_cls(design, _scene(task), dt, **(backend_options or {}))
    try:
        commands = proxy_commands(task, design, actions)
        return record(sim, commands, round(task.control_dt / dt), snapshots)
    finally:
        sim.close()


def proxy_errors(
    task: Task,
    backend: str | type,
    params: dict[str, float],
    reference: Trajectory,
    dt: float = 0.01,
    backend_options: dict[str, Any] | None = None,
    held_out: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Per snapshot (surface, skeleton) errors of the proxy with ``params`` against
    ``reference`` (the FEM's calibration trajectory, or with ``held_out`` its held-out
    one), m; a diverged simulation scores ``DIVERGED_ERROR`` everywhere."""
    try:
        trajectory = proxy_trajectory(task, backend, params, dt, backend_options, held_out)
    except SimulationDiverged:
        failed = np.full(len(reference.times), DIVERGED_ERROR)
        return failed, failed.copy()
    if trajectory.surface.shape != reference.surface.shape:
        raise ValueError(
            f"the reference has {len(reference.times)} snapshots, the proxy "
            f"{len(trajectory.times)}: not the same trajectory"
        )
    return snapshot_errors(trajectory, reference)


def _scale_range(group: str) -> tuple[float, float]:
    for kind, bounds in SCALE_RANGE.items():
        if kind in group:
            return bounds
    raise ValueError(f"group {group!r} names no kind of {sorted(SCALE_RANGE)}")


@dataclass
class CalibrationResult:
    """What a calibration found and how well it fits.

    Errors are mean surface-vertex distances, m (``skeleton_*``: skeleton state points):
    ``optimization_*`` over the calibration trajectory the fit minimizes, ``validation_*``
    over the held-out trajectory (module docstring); ``*_percent`` in % of the task's
    characteristic length. ``nominal_*`` are the uncalibrated design's. ``wall_time`` is
    the optimization's (the FEM references are computed once beforehand,
    ``reference_time``, and cached).
    """

    robot: str
    backend: str
    params: dict[str, float]
    scales: dict[str, float]
    loss: float
    optimization_error: float
    validation_error: float
    skeleton_optimization_error: float
    skeleton_validation_error: float
    characteristic_length: float
    trials: int
    seed: int
    sampler: str
    wall_time: float
    snapshot_errors: list[float] = field(default_factory=list)
    validation_snapshot_errors: list[float] = field(default_factory=list)
    nominal_optimization_error: float = float("nan")
    nominal_validation_error: float = float("nan")
    reference_time: float = float("nan")
    reference: str = ""
    reference_sha256: str = ""
    validation_reference: str = ""
    validation_reference_sha256: str = ""
    date: str = ""
    note: str = ""  # what became of the record after its fit (:func:`revalidate`)

    def percent(self, error: float) -> float:
        return 100.0 * error / self.characteristic_length

    def record(self) -> dict[str, Any]:
        """The JSON record shipped in ``tasks/params/``."""
        record = dict(self.__dict__)
        for name in ("optimization", "validation", "nominal_optimization", "nominal_validation"):
            record[f"{name}_error_percent"] = self.percent(getattr(self, f"{name}_error"))
        return record

    def report(self) -> str:
        """A markdown table of the fit."""
        mm = 1000.0
        rows = [
            ("optimization (the calibration trajectory)", self.optimization_error),
            ("validation (the held-out trajectory)", self.validation_error),
            ("optimization, skeleton points", self.skeleton_optimization_error),
            ("validation, skeleton points", self.skeleton_validation_error),
            ("optimization, uncalibrated design", self.nominal_optimization_error),
            ("validation, uncalibrated design", self.nominal_validation_error),
        ]
        reference = (
            f"; FEM reference {self.reference_time:.0f} s"
            if np.isfinite(self.reference_time)
            else ""
        )
        lines = [
            f"Calibration of the {self.robot} proxy on {self.backend}: {self.trials} trials "
            f"({self.sampler}, seed {self.seed}), {self.wall_time:.0f} s{reference}",
            "",
            "| snapshots | mean error (mm) | % of length |",
            "|---|---|---|",
        ]
        lines += [f"| {name} | {mm * e:.2f} | {self.percent(e):.2f} |" for name, e in rows]
        scales = ", ".join(f"{g} ×{s:.3g}" for g, s in sorted(self.scales.items()))
        lines += ["", f"Scales of the nominal values: {scales}"]
        return "\n".join(lines)

    def plot(self, path: str | Path) -> Path:
        """PNG of the error per snapshot: the calibration trajectory's, the held-out one's."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 1, figsize=(8, 5.6))
        limit = 30.0 * self.characteristic_length  # 3 % of the length, mm
        for ax, errors, mean, what, per_step in (
            (
                axes[0],
                self.snapshot_errors,
                self.optimization_error,
                "optimization",
                SNAPSHOTS_PER_STEP,
            ),
            (
                axes[1],
                self.validation_snapshot_errors,
                self.validation_error,
                "held-out validation",
                VALIDATION_SNAPSHOTS_PER_STEP,
            ),
        ):
            ax.plot(1000.0 * np.asarray(errors), ".-", ms=3, lw=0.8)
            ax.axhline(limit, color="C3", lw=0.8, ls="--", label="3 % of the length")
            ax.set_xlabel(f"snapshot ({per_step} per env step)")
            ax.set_ylabel("mean surface error (mm)")
            ax.set_title(f"{what}: {mm_(mean)} mm ({self.percent(mean):.1f} %)", fontsize=9)
            ax.legend(fontsize=8)
        fig.suptitle(f"{self.robot} proxy on {self.backend} vs FEM", fontsize=10)
        fig.tight_layout()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path


def mm_(error: float) -> str:
    return f"{1000.0 * error:.1f}"


def calibrate(
    task: Task,
    backend: str = "mujoco",
    trials: int = 100,
    seed: int = 0,
    dt: float = 0.01,
    reference: Trajectory | None = None,
    fem_options: dict[str, Any] | None = None,
    sampler: str = "gp",
    validation: Trajectory | None = None,
    groups: dict[str, tuple[str, ...]] | None = None,
    backend_options: dict[str, Any] | None = None,
    progress: bool = False,
    nominal: dict[str, float] | None = None,
) -> CalibrationResult:
    """Fit the proxy's parameter groups so that it moves like the reference (the FEM).

    Args:
        task: the task (its nominal design is the starting point).
        backend: proxy backend name.
        trials: optuna trials (the first is the starting point, all scales 1).
        seed: sampler seed.
        dt: simulation step of both models, s.
        reference: the trajectory to fit; None computes (or loads) the FEM's.
        fem_options: FEM backend keywords for the reference (e.g. ``resolution``).
        sampler: ``"gp"`` (Gaussian process) or ``"tpe"``.
        validation: the held-out trajectory the fit is judged on; None computes (or
            loads) the FEM's.
        groups: parameter groups to fit; None takes ``task.calibration_groups``.
        backend_options: proxy backend keywords.
        progress: show optuna's progress bar.
        nominal: the starting parameters the scales multiply; None: the design's own.
    """
    import optuna

    groups = dict(task.calibration_groups if groups is None else groups)
    if not groups:
        raise ValueError(f"{type(task).__name__} defines no calibration_groups")
    for group in groups:
        _scale_range(group)  # a group that names no kind fails before any simulation
    reference_time = float("nan")
    if reference is None or validation is None:
        begin = time.perf_counter()
        if reference is None:
            reference = fem_reference(task, dt, fem_options)
        if validation is None:
            validation = fem_reference(task, dt, fem_options, held_out=True)
        reference_time = time.perf_counter() - begin
    start = time.perf_counter()
    backend_cls = registry.load_backend(backend, "proxy")
    nominal = nominal_params(task.design) if nominal is None else dict(nominal)

    def errors(params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        return proxy_errors(task, backend_cls, params, reference, dt, backend_options)

    def held_out_errors(params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        return proxy_errors(task, backend_cls, params, validation, dt, backend_options, True)

    def objective(trial: optuna.Trial) -> float:
        scales = {g: trial.suggest_float(g, *_scale_range(g), log=True) for g in groups}
        surface, _ = errors(group_params(nominal, groups, scales))
        return float(surface.mean())

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if sampler == "gp":
        try:
            import torch  # noqa: F401  (optuna's GP sampler is built on it)
        except ImportError as err:
            raise ImportError(
                "the 'gp' sampler needs torch (pip install 'softproxy-bench[agents]'); "
                "or use sampler='tpe'"
            ) from err
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    chosen = {
        "gp": lambda: optuna.samplers.GPSampler(seed=seed),
        "tpe": lambda: optuna.samplers.TPESampler(seed=seed, multivariate=True),
    }
    if sampler not in chosen:
        raise ValueError(f"sampler must be one of {sorted(chosen)}, got {sampler!r}")
    study = optuna.create_study(direction="minimize", sampler=chosen[sampler]())
    study.enqueue_trial({g: 1.0 for g in groups})  # the physically derived start
    study.optimize(objective, n_trials=trials, show_progress_bar=progress)
    scales = dict(study.best_params)
    params = group_params(nominal, groups, scales)
    surface, skeleton = errors(params)
    held_out, held_out_skeleton = held_out_errors(params)
    # The record holds what was fitted (and any start that is not the design's own): a
    # parameter no group covers stays the design's, so a task argument that sets it (the
    # Multigait's friction) keeps its effect in an env that loads the record.
    fitted = {n for patterns in groups.values() for n in group_names(nominal, patterns)}
    design = nominal_params(task.design)
    params = {n: v for n, v in params.items() if n in fitted or v != design[n]}
    nominal_surface, _ = errors(nominal)
    nominal_held_out, _ = held_out_errors(nominal)
    wall_time = time.perf_counter() - start
    return CalibrationResult(
        robot=task.robot,
        backend=backend,
        params=params,
        scales=scales,
        loss=float(study.best_value),
        optimization_error=float(surface.mean()),
        validation_error=float(held_out.mean()),
        skeleton_optimization_error=float(skeleton.mean()),
        skeleton_validation_error=float(held_out_skeleton.mean()),
        characteristic_length=float(task.characteristic_length),
        trials=trials,
        seed=seed,
        sampler=sampler,
        wall_time=wall_time,
        snapshot_errors=[float(e) for e in surface],
        validation_snapshot_errors=[float(e) for e in held_out],
        nominal_optimization_error=float(nominal_surface.mean()),
        nominal_validation_error=float(nominal_held_out.mean()),
        reference_time=reference_time,
        date=datetime.date.today().isoformat(),
    )


def record_references(task: Task, backend: str, dt: float = 0.01) -> tuple[Trajectory, Trajectory]:
    """The FEM trajectories a backend's shipped record was fitted to and validated on
    (each checked against its sha256); a record without a held-out one gets the FEM's,
    computed or loaded from the cache."""
    path = task.params_file(backend)
    record = load_params_file(path)
    references = []
    for key, held_out in (("reference", False), ("validation_reference", True)):
        if record.get(key):
            trajectory = load_reference(path.parent / record[key])
            if reference_digest(trajectory) != record[f"{key}_sha256"]:
                raise ValueError(f"{path}: its {key} file does not match its sha256")
        else:
            trajectory = fem_reference(task, dt, held_out=held_out)
        references.append(trajectory)
    return references[0], references[1]


def revalidate(
    task: Task, backend: str, note: str, out: str | Path | None = None, dt: float = 0.01
) -> CalibrationResult:
    """Restate a shipped record's errors on the task's current proxy, its parameters kept.

    For a change of the proxy's structure that the parameters still fit (the Trunk's
    segments per half, say): the errors, per-snapshot errors and the uncalibrated design's
    errors are computed again against the record's own references (a record without a
    held-out one gets the FEM's, computed or loaded from the cache, and shipped beside
    it); the fit's provenance (trials, seed, wall time, loss, date) stays, and ``note``
    says what changed. Writes the record and its plot (to ``out``, with copies of the
    references, or by default to the shipped place) and returns it.
    """
    path = task.params_file(backend)
    record = load_params_file(path)
    reference, validation = record_references(task, backend, dt)
    names = {f.name for f in fields(CalibrationResult)}
    result = CalibrationResult(**{k: v for k, v in record.items() if k in names})
    params, nominal = record["params"], nominal_params(task.design)
    surface, skeleton = proxy_errors(task, backend, params, reference, dt)
    held_out, held_out_skeleton = proxy_errors(task, backend, params, validation, dt, None, True)
    nominal_surface, _ = proxy_errors(task, backend, nominal, reference, dt)
    nominal_held_out, _ = proxy_errors(task, backend, nominal, validation, dt, None, True)
    result.optimization_error = float(surface.mean())
    result.validation_error = float(held_out.mean())
    result.skeleton_optimization_error = float(skeleton.mean())
    result.skeleton_validation_error = float(held_out_skeleton.mean())
    result.snapshot_errors = [float(e) for e in surface]
    result.validation_snapshot_errors = [float(e) for e in held_out]
    result.nominal_optimization_error = float(nominal_surface.mean())
    result.nominal_validation_error = float(nominal_held_out.mean())
    result.note = note
    shipped_validation = bool(record.get("validation_reference"))
    write(
        result,
        task,
        out,
        None if out is None else reference,
        None if out is None and shipped_validation else validation,
    )
    return result


# The shipped reference: positions in units of QUANTUM (10 µm) as int16 (±0.33 m), so
# that the trajectory a record was fitted to ships small; the rounding moves a mean
# error by at most QUANTUM / 2.
QUANTUM = 1e-5  # m


def _quantize(trajectory: Trajectory) -> dict[str, np.ndarray]:
    quantized = {}
    for name in ("surface", "skeleton"):
        values = np.round(getattr(trajectory, name) / QUANTUM)
        if np.abs(values).max() > np.iinfo(np.int16).max:
            raise ValueError(f"{name} leaves the ±0.33 m range of a shipped reference")
        quantized[name] = values.astype(np.int16)
    return quantized


def reference_digest(trajectory: Trajectory) -> str:
    """SHA-256 of a trajectory as shipped (quantized): which reference a record fits."""
    digest = hashlib.sha256()
    for values in _quantize(trajectory).values():
        digest.update(np.ascontiguousarray(values).tobytes())
    return digest.hexdigest()


def save_reference(path: str | Path, trajectory: Trajectory) -> Path:
    """Write a trajectory compactly (positions rounded to ``QUANTUM``); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, times=trajectory.times, quantum=QUANTUM, **_quantize(trajectory))
    return path


def load_reference(path: str | Path) -> Trajectory:
    """A trajectory written by :func:`save_reference`."""
    with np.load(path) as data:
        quantum = float(data["quantum"])
        return Trajectory(
            data["times"],
            data["surface"].astype(float) * quantum,
            data["skeleton"].astype(float) * quantum,
        )


def reference_file(task: Task, folder: str | Path | None = None, held_out: bool = False) -> Path:
    """Where the FEM reference a task's shipped records were fitted to lives (with
    ``held_out``: the held-out trajectory they are validated on)."""
    folder = task.params_file("fem").parent if folder is None else Path(folder)
    return folder / f"{task.robot}-fem-{'validation' if held_out else 'reference'}.npz"


def write(
    result: CalibrationResult,
    task: Task,
    out: str | Path | None = None,
    reference: Trajectory | None = None,
    validation: Trajectory | None = None,
) -> Path:
    """Save the record where the task ships its parameters (or under ``out``), with the
    error plot beside it and, given them, the reference it was fitted to and the held-out
    one it was validated on (quantized, shared by the backends' records); returns the
    JSON path."""
    path = (
        task.params_file(result.backend)
        if out is None
        else Path(out) / (f"{result.robot}-{result.backend}.json")
    )
    for trajectory, prefix, held_out in (
        (reference, "reference", False),
        (validation, "validation_reference", True),
    ):
        if trajectory is not None:
            saved = save_reference(reference_file(task, path.parent, held_out), trajectory)
            setattr(result, prefix, saved.name)
            setattr(result, f"{prefix}_sha256", reference_digest(trajectory))
    save_params_file(path, result.record())
    result.plot(path.with_suffix(".png"))
    return path
