"""What several commands share: the error type, env and agent look-ups, argument types and
the recording options and line."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from softproxy_bench import registry
from softproxy_bench.design import RobotDesign
from softproxy_bench.simulation import Fidelity


class BadInput(Exception):
    """Bad input on the command line: ``main`` prints it as one line, exit status 2."""


def env_entry(env_id: str) -> tuple[str, Fidelity]:
    """(task name, fidelity) of an environment ID; refuses a transfer ID or an unknown one."""
    ids = registry.env_ids()
    if env_id in ids:
        return ids[env_id]
    if env_id in registry.transfer_ids():
        raise BadInput(f"{env_id} is a transfer ID: run it with `softproxy transfer {env_id}`")
    raise BadInput(f"unknown environment ID {env_id!r}; use one of {sorted(ids)} (softproxy list)")


def transfer_id(task_name: str) -> str | None:
    """The task's transfer ID, if it has one."""
    return next((id_ for id_, task in registry.transfer_ids().items() if task == task_name), None)


def check_backend(backend: str | None, fidelity: Fidelity, design: RobotDesign, what: str) -> None:
    """Refuse a ``--backend`` that is not an installed backend of the fidelity that builds
    the design (before an env or a reference is built)."""
    names = registry.backend_names(fidelity, design)
    if backend is not None and backend not in names:
        raise BadInput(
            f"--backend {backend!r} cannot run {what}; installed {fidelity} backends that "
            f"can: {names}"
        )


def installed_agent(name: str) -> Any:
    """The installed agent ``--agent NAME``."""
    plugins = registry.agents()
    if name not in plugins:
        raise BadInput(f"--agent {name!r} is not installed; use one of {sorted(plugins)}")
    return plugins[name].loaded


def env_kwargs(
    backend: str | None, fidelity: Fidelity, agent: Any, name: str
) -> tuple[dict[str, Any], str]:
    """``gym.make`` keywords for the agent's env, and its name for the output."""
    kwargs: dict[str, Any] = {"backend": backend} if backend else {}
    if fidelity == "fem" and getattr(agent, "proxy_layout", False):
        # A heuristic in the proxy's action layout drives the FEM's actuators through the
        # task's configuration command (open loop), as the FEM env offers.
        kwargs["command"] = "configuration"
        name = f"{name} (configuration command)"
    return kwargs, name


def bounded(kind: type, low: float, strict: bool) -> Callable[[str], Any]:
    """An argparse type: a finite ``kind`` above ``low`` (or at it, unless ``strict``);
    argparse names the argument in its error."""
    relation = ">" if strict else ">="
    name = "an integer" if kind is int else "a number"

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            value = None
        inside = value is not None and np.isfinite(value)
        if not (inside and (value > low if strict else value >= low)):
            raise argparse.ArgumentTypeError(f"must be {name} {relation} {low:g}, got {text!r}")
        return value

    return parse


positive_int = bounded(int, 1, strict=False)
nonnegative_float = bounded(float, 0, strict=False)
positive_float = bounded(float, 0, strict=True)


def recording_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--rrd FILE`` and ``--rrd-rate HZ`` of rollout, evaluate and transfer."""
    parser.add_argument("--rrd", default=None, metavar="FILE", help=what)
    parser.add_argument(
        "--rrd-rate",
        type=positive_float,
        default=None,
        metavar="HZ",
        help="frames per second of sim time (default: every physics step, 1/dt = 100 Hz)",
    )


def significant(value: float, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits in fixed point: a FEM's real-time factor
    (~0.01) must not print as 0.0, nor a fast proxy's (~1000) as 1e+03."""
    if not (math.isfinite(value) and value > 0):
        return f"{value:.{digits}g}"
    decimals = max(0, digits - 1 - math.floor(math.log10(value)))
    return f"{value:.{decimals}f}"


def recording_line(recorder: Any, path: str, rate: float | None, dt: float) -> str:
    """The ``recording`` line: the file, its frames per prefix and their rate."""
    from softproxy_bench.viz import frame_interval

    hz = 1.0 / (frame_interval(dt, rate) * dt)
    frames = ", ".join(f"{n} frames of {prefix}/" for prefix, n in recorder.frames.items())
    return f"{path} ({frames} at {significant(hz)} Hz of sim_time)"
