"""Calibration of a proxy against the FEM by Bayesian optimization (optuna).

The method of the paper, step 1. Both models are driven open-loop through the task's
calibration trajectory (``task.calibration_actions()``: extreme and resting
configurations) in the robot's scene without its objects: the proxy by its configuration
command, the FEM by the shared configuration command (``task.configuration_command``).
Twice per env step both are snapshotted: the shared surface mesh and the skeleton state
points. The error of a snapshot is the mean distance between corresponding surface
vertices, m. Every 5th snapshot (0, 5, 10, …) is for optimization; the others validate.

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
    "reference_digest",
    "reference_file",
    "save_reference",
    "snapshot_errors",
    "split",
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


SNAPSHOTS_PER_STEP = 2


def record(sim: Simulation, commands: np.ndarray, substeps: int) -> Trajectory:
    """Reset ``sim``, then per command: actuate and step ``substeps``, snapshotting
    ``SNAPSHOTS_PER_STEP`` times evenly (the last at the end of the env step)."""
    sim.reset()
    times, surface, skeleton = [], [], []
    cuts = np.linspace(0, substeps, SNAPSHOTS_PER_STEP + 1).round().astype(int)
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


def fem_reference(
    task: Task, dt: float = 0.01, fem_options: dict[str, Any] | None = None, cache: bool = True
) -> Trajectory:
    """The FEM's trajectory under the calibration actions, cached on disk."""
    fem_options = dict(fem_options or {})
    actions = np.asarray(task.calibration_actions(), dtype=float)
    commands = np.array([task.configuration_command(a) for a in actions])
    fem_cls = registry.load_backend("fem", "fem")
    key = hashlib.sha256(
        pickle.dumps((task.design, _scene(task), dt, sorted(fem_options.items()), commands))
        + _source_digest(fem_cls)
    ).hexdigest()[:20]
    path = _cache_dir() / "fem" / f"{task.robot}-{key}.npz"
    if cache and path.is_file():
        with np.load(path) as data:
            return Trajectory(data["times"], data["surface"], data["skeleton"])
    fem = fem_cls(task.design, _scene(task), dt, **fem_options)
    trajectory = record(fem, commands, round(task.control_dt / dt))
    fem.close()
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **trajectory.__dict__)
    return trajectory


def split(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(optimization, validation) snapshot indices: every 5th, and the rest."""
    index = np.arange(n)
    return index[::5], np.setdiff1d(index, index[::5])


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


def proxy_commands(task: Task, design: RobotDesign) -> np.ndarray:
    """The proxy commands of the calibration actions for a proxy built from ``design``:
    its own κ_max scale the actions, as in an env whose parameters are those."""
    trial = copy.copy(task)
    trial.design = design
    return np.array([trial.command(a, "proxy") for a in task.calibration_actions()])


def proxy_trajectory(
    task: Task,
    backend: str | type,
    params: dict[str, float],
    dt: float = 0.01,
    backend_options: dict[str, Any] | None = None,
) -> Trajectory:
    """The proxy's trajectory under the calibration actions with ``params`` (any subset
    of :func:`~softproxy_bench.params.nominal_params`, over the nominal design)."""
    backend_cls = registry.load_backend(backend, "proxy") if isinstance(backend, str) else backend
    design = apply_params(task.design, params)
    sim = backend_cls(design, _scene(task), dt, **(backend_options or {}))
    try:
        return record(sim, proxy_commands(task, design), round(task.control_dt / dt))
    finally:
        sim.close()


def proxy_errors(
    task: Task,
    backend: str | type,
    params: dict[str, float],
    reference: Trajectory,
    dt: float = 0.01,
    backend_options: dict[str, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per snapshot (surface, skeleton) errors of the proxy with ``params`` against
    ``reference``, m; a diverged simulation scores ``DIVERGED_ERROR`` everywhere."""
    try:
        trajectory = proxy_trajectory(task, backend, params, dt, backend_options)
    except SimulationDiverged:
        failed = np.full(len(reference.times), DIVERGED_ERROR)
        return failed, failed.copy()
    if trajectory.surface.shape != reference.surface.shape:
        raise ValueError(
            f"the reference has {len(reference.times)} snapshots, the proxy "
            f"{len(trajectory.times)}: not the same calibration trajectory"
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

    Errors are mean surface-vertex distances, m (``skeleton_*``: skeleton state points);
    ``*_percent`` in % of the task's characteristic length. ``nominal_*`` are the
    uncalibrated design's. ``wall_time`` is the optimization's (the FEM reference is
    computed once beforehand, ``reference_time``, and cached).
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
    nominal_optimization_error: float = float("nan")
    nominal_validation_error: float = float("nan")
    reference_time: float = float("nan")
    reference: str = ""
    reference_sha256: str = ""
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
            ("optimization (every 5th snapshot)", self.optimization_error),
            ("validation (the others)", self.validation_error),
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
        """PNG of the error per snapshot, optimization and validation marked."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        errors = 1000.0 * np.asarray(self.snapshot_errors)
        opt, val = split(len(errors))
        fig, ax = plt.subplots(figsize=(8, 3.4))
        ax.plot(errors, color="0.7", lw=1)
        ax.plot(opt, errors[opt], "o", ms=4, label="optimization")
        ax.plot(val, errors[val], ".", label="validation")
        limit = 30.0 * self.characteristic_length  # 3 % of the length, mm
        ax.axhline(limit, color="C3", lw=0.8, ls="--", label="3 % of the length")
        ax.set_xlabel(f"snapshot ({SNAPSHOTS_PER_STEP} per env step)")
        ax.set_ylabel("mean surface error (mm)")
        ax.set_title(
            f"{self.robot} proxy on {self.backend} vs FEM: validation "
            f"{mm_(self.validation_error)} mm ({self.percent(self.validation_error):.1f} %)"
        )
        ax.legend(fontsize=8)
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
    if reference is None:
        begin = time.perf_counter()
        reference = fem_reference(task, dt, fem_options)
        reference_time = time.perf_counter() - begin
    start = time.perf_counter()
    backend_cls = registry.load_backend(backend, "proxy")
    nominal = nominal_params(task.design) if nominal is None else dict(nominal)
    opt, val = split(len(reference.times))

    def errors(params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        return proxy_errors(task, backend_cls, params, reference, dt, backend_options)

    def objective(trial: optuna.Trial) -> float:
        scales = {g: trial.suggest_float(g, *_scale_range(g), log=True) for g in groups}
        surface, _ = errors(group_params(nominal, groups, scales))
        return float(surface[opt].mean())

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
    # The record holds what was fitted (and any start that is not the design's own): a
    # parameter no group covers stays the design's, so a task argument that sets it (the
    # Multigait's friction) keeps its effect in an env that loads the record.
    fitted = {n for patterns in groups.values() for n in group_names(nominal, patterns)}
    design = nominal_params(task.design)
    params = {n: v for n, v in params.items() if n in fitted or v != design[n]}
    nominal_surface, _ = errors(nominal)
    wall_time = time.perf_counter() - start
    return CalibrationResult(
        robot=task.robot,
        backend=backend,
        params=params,
        scales=scales,
        loss=float(study.best_value),
        optimization_error=float(surface[opt].mean()),
        validation_error=float(surface[val].mean()),
        skeleton_optimization_error=float(skeleton[opt].mean()),
        skeleton_validation_error=float(skeleton[val].mean()),
        characteristic_length=float(task.characteristic_length),
        trials=trials,
        seed=seed,
        sampler=sampler,
        wall_time=wall_time,
        snapshot_errors=[float(e) for e in surface],
        nominal_optimization_error=float(nominal_surface[opt].mean()),
        nominal_validation_error=float(nominal_surface[val].mean()),
        reference_time=reference_time,
        date=datetime.date.today().isoformat(),
    )


def revalidate(
    task: Task, backend: str, note: str, out: str | Path | None = None, dt: float = 0.01
) -> CalibrationResult:
    """Restate a shipped record's errors on the task's current proxy, its parameters kept.

    For a change of the proxy's structure that the parameters still fit (the Trunk's
    segments per half, say): the errors, per-snapshot errors and the uncalibrated design's
    errors are computed again against the record's own reference; the fit's provenance
    (trials, seed, wall time, loss, date) stays, and ``note`` says what changed. Writes
    the record and its plot (to ``out``, with a copy of the reference, or by default to the
    shipped place) and returns it.
    """
    path = task.params_file(backend)
    record = load_params_file(path)
    reference = load_reference(path.parent / record["reference"])
    if reference_digest(reference) != record["reference_sha256"]:
        raise ValueError(f"{path}: its reference file does not match its sha256")
    names = {f.name for f in fields(CalibrationResult)}
    result = CalibrationResult(**{k: v for k, v in record.items() if k in names})
    opt, val = split(len(reference.times))
    surface, skeleton = proxy_errors(task, backend, record["params"], reference, dt)
    nominal, _ = proxy_errors(task, backend, nominal_params(task.design), reference, dt)
    result.optimization_error = float(surface[opt].mean())
    result.validation_error = float(surface[val].mean())
    result.skeleton_optimization_error = float(skeleton[opt].mean())
    result.skeleton_validation_error = float(skeleton[val].mean())
    result.snapshot_errors = [float(e) for e in surface]
    result.nominal_optimization_error = float(nominal[opt].mean())
    result.nominal_validation_error = float(nominal[val].mean())
    result.note = note
    write(result, task, out, None if out is None else reference)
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


def reference_file(task: Task, folder: str | Path | None = None) -> Path:
    """Where the FEM reference a task's shipped records were fitted to lives."""
    folder = task.params_file("fem").parent if folder is None else Path(folder)
    return folder / f"{task.robot}-fem-reference.npz"


def write(
    result: CalibrationResult,
    task: Task,
    out: str | Path | None = None,
    reference: Trajectory | None = None,
) -> Path:
    """Save the record where the task ships its parameters (or under ``out``), with the
    error plot beside it and, given one, the reference it was fitted to (quantized,
    shared by the backends' records); returns the JSON path."""
    path = (
        task.params_file(result.backend)
        if out is None
        else Path(out) / (f"{result.robot}-{result.backend}.json")
    )
    if reference is not None:
        ref_path = save_reference(reference_file(task, path.parent), reference)
        result.reference = ref_path.name
        result.reference_sha256 = reference_digest(reference)
    save_params_file(path, result.record())
    result.plot(path.with_suffix(".png"))
    return path
