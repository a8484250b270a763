"""``softproxy calibrate``: fit a proxy's parameters to the FEM (or restate a shipped fit's
errors), writing the record, its plot and references."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from softproxy_bench import registry
from softproxy_bench.cli.common import BadInput, check_backend, positive_int

#: Where ``calibrate`` writes unless told (relative to the working directory): a fit must
#: not replace the installed package's record unless asked to (``--ship``).
CALIBRATION_OUT = Path("calibration")


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``calibrate`` and its options."""
    calibrate = commands.add_parser(
        "calibrate",
        help="fit a proxy's parameters to the FEM (optuna); write ./calibration/ (or, with "
        "--ship, the task's shipped record)",
    )
    calibrate.add_argument("robot", help="robot or task name, e.g. Trunk or multigait")
    calibrate.add_argument("--backend", default="mujoco", help="proxy backend (default mujoco)")
    calibrate.add_argument("--trials", type=positive_int, default=100)
    calibrate.add_argument("--seed", type=int, default=0)
    calibrate.add_argument("--dt", type=float, default=0.01, help="time step of both models, s")
    calibrate.add_argument("--sampler", choices=("gp", "tpe"), default="gp")
    calibrate.add_argument("--fem-resolution", type=int, default=None, help="FEM mesh resolution")
    where = calibrate.add_mutually_exclusive_group()
    where.add_argument(
        "--out",
        default=None,
        help=f"output folder for the record, its plot and reference (default ./{CALIBRATION_OUT}/)",
    )
    where.add_argument(
        "--ship",
        action="store_true",
        help="overwrite the task's shipped record, plot and reference in the installed "
        "package (tasks/params/), which envs load by default",
    )
    calibrate.add_argument(
        "--reference",
        default=None,
        help="fit to a stored reference trajectory (.npz, e.g. the shipped one) instead of "
        "computing the FEM's",
    )
    calibrate.add_argument(
        "--validation",
        default=None,
        help="judge the fit on a stored held-out trajectory (.npz, e.g. the shipped one) "
        "instead of computing the FEM's",
    )
    calibrate.add_argument("--no-progress", action="store_true", help="no progress bar")
    calibrate.add_argument(
        "--revalidate",
        metavar="NOTE",
        default=None,
        help="no fit: restate the shipped record's errors on the current proxy, its "
        "parameters kept, with NOTE saying what changed; written to --out (--ship: over "
        "the shipped record)",
    )
    calibrate.set_defaults(func=run)


def _calibration_task(robot: str) -> Any:
    """The task instance of ``calibrate ROBOT`` (a robot or a task name)."""
    plugins = registry.tasks()
    by_robot = {plugin.loaded.robot.lower(): name for name, plugin in plugins.items()}
    name = by_robot.get(robot.lower(), robot.lower())
    if name not in plugins:
        robots = sorted(plugin.loaded.robot for plugin in plugins.values())
        raise BadInput(
            f"unknown robot {robot!r}; use one of {robots} (or a task: {sorted(plugins)})"
        )
    return registry.load_task(name)()


def _record_path(task: Any, backend: str, out: Path | None) -> Path:
    """Where ``calibration.write`` puts the record: the shipped place or under ``out``."""
    return task.params_file(backend) if out is None else out / f"{task.robot}-{backend}.json"


def _revalidate(args: argparse.Namespace, task: Any, out: Path | None) -> int:
    """``--revalidate NOTE``: the shipped record's errors restated on the current proxy."""
    from softproxy_bench import calibration

    shipped = task.params_file(args.backend)
    if not shipped.is_file():
        raise BadInput(
            f"--revalidate: the {task.robot} ships no {args.backend} record ({shipped}); "
            "calibrate one first"
        )
    result = calibration.revalidate(task, args.backend, args.revalidate, out, args.dt)
    print(result.report())
    print(f"note: {result.note}")
    print(f"parameters {_record_path(task, args.backend, out)}")
    return 0


def _check_stored(args: argparse.Namespace, task: Any) -> None:
    """Refuse a ``--reference`` or ``--validation`` that is no file, before any FEM runs."""
    from softproxy_bench import calibration

    for flag, given, held_out in (
        ("--reference", args.reference, False),
        ("--validation", args.validation, True),
    ):
        if given and not Path(given).is_file():
            raise BadInput(
                f"{flag} {given}: no such file; give a stored reference (.npz), "
                f"e.g. {calibration.reference_file(task, held_out=held_out)}"
            )


def _references(args: argparse.Namespace, task: Any) -> tuple[Any, Any]:
    """The calibration and held-out trajectories: the stored ones given, else the FEM's
    (computed once, then cached)."""
    from softproxy_bench import calibration

    fem_options = {"resolution": args.fem_resolution} if args.fem_resolution else {}
    references = []
    for given, held_out, what in (
        (args.reference, False, "calibration"),
        (args.validation, True, "held-out"),
    ):
        if given:
            print(f"{what} trajectory {given}", flush=True)
            references.append(calibration.load_reference(given))
        else:
            print(
                f"FEM {what} trajectory of {task.robot} (computed once, then cached) ...",
                flush=True,
            )
            references.append(calibration.fem_reference(task, args.dt, fem_options, True, held_out))
    reference, validation = references
    return reference, validation


def run(args: argparse.Namespace) -> int:
    """Fit (or revalidate) and print the report and where it was written."""
    from softproxy_bench import calibration

    task = _calibration_task(args.robot)
    # Checked before the FEM reference, which takes minutes: calibration fits a proxy.
    what = f"the {task.robot} (calibration fits a proxy to the FEM)"
    check_backend(args.backend, "proxy", task.design, what)
    if not getattr(task, "calibration_groups", None):
        raise BadInput(f"the {task.robot} task defines no calibration_groups to fit")
    out = None if args.ship else Path(args.out or CALIBRATION_OUT)
    if args.revalidate:
        return _revalidate(args, task, out)
    _check_stored(args, task)
    begin = time.perf_counter()
    reference, validation = _references(args, task)
    reference_time = time.perf_counter() - begin
    result = calibration.calibrate(
        task,
        args.backend,
        trials=args.trials,
        seed=args.seed,
        dt=args.dt,
        reference=reference,
        sampler=args.sampler,
        progress=not args.no_progress,
        validation=validation,
    )
    result.reference_time = reference_time
    path = calibration.write(result, task, out, reference, validation)
    print(result.report())
    print(f"parameters {path}")
    print(f"plot       {path.with_suffix('.png')}")
    print(f"references {path.parent / result.reference}, {result.validation_reference}")
    return 0
