"""A proxy's physical parameters as data: read them off a design, write them back, perturb
them, and keep them in JSON files.

A parameter set is a flat ``{name: value}`` dict in SI units. Names:

- ``{beam}.young`` (Pa), ``{beam}.mass`` (kg), ``{beam}.damping_time`` (s) per beam;
- ``{beam}.dof{d}.curvature_max`` (1/m) per bending DoF (its rate limit scales with it,
  so a DoF still sweeps its range in the same time);
- ``{beam}.dof{d}.ramp_time`` (s) per bending DoF: the time its command takes from 0 to
  κ_max at the rate limit, κ_max / curvature_rate (how fast the FEM's actuators realize
  a configuration is a property of theirs that the proxy has to match; a design's own
  value is the fastest its actuators can, and calibration only lengthens it);
- ``friction`` (Coulomb coefficient of the robot with the floor and objects).

Every parameter is positive (friction may be 0), so a multiplicative perturbation keeps
its sign.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from softproxy_bench.design import RobotDesign

__all__ = ["apply_params", "load_params_file", "nominal_params", "perturb", "save_params_file"]

_BEAM_FIELDS = ("young", "mass", "damping_time")


def nominal_params(design: RobotDesign) -> dict[str, float]:
    """The design's own values of every parameter."""
    params: dict[str, float] = {}
    for beam in design.beams:
        for field in _BEAM_FIELDS:
            params[f"{beam.name}.{field}"] = float(getattr(beam, field))
        for d, dof in enumerate(beam.dofs):
            params[f"{beam.name}.dof{d}.curvature_max"] = float(dof.curvature_max)
            params[f"{beam.name}.dof{d}.ramp_time"] = float(dof.curvature_max / dof.curvature_rate)
    params["friction"] = float(design.friction)
    return params


def apply_params(design: RobotDesign, params: dict[str, float]) -> RobotDesign:
    """A copy of ``design`` with ``params`` (any subset of :func:`nominal_params`) set.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones) or a value
            that is not finite and positive (friction: not negative).
    """
    known = nominal_params(design)
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise ValueError(f"unknown proxy parameters {unknown}; valid: {sorted(known)}")
    for name, value in params.items():
        low_ok = value >= 0 if name == "friction" else value > 0
        if not (np.isfinite(value) and low_ok):
            raise ValueError(f"parameter {name!r} must be finite and positive, got {value}")
    beams = []
    for beam in design.beams:
        changes: dict[str, Any] = {
            field: params[f"{beam.name}.{field}"]
            for field in _BEAM_FIELDS
            if f"{beam.name}.{field}" in params
        }
        dofs = []
        for d, dof in enumerate(beam.dofs):
            kappa = params.get(f"{beam.name}.dof{d}.curvature_max", dof.curvature_max)
            ramp = params.get(f"{beam.name}.dof{d}.ramp_time")
            if ramp is None or ramp == dof.curvature_max / dof.curvature_rate:
                rate = dof.curvature_rate * (kappa / dof.curvature_max)  # exact round trip
            else:
                rate = kappa / ramp
            dofs.append(replace(dof, curvature_max=kappa, curvature_rate=rate))
        beams.append(replace(beam, dofs=tuple(dofs), **changes))
    return replace(design, beams=tuple(beams), friction=params.get("friction", design.friction))


def perturb(params: dict[str, float], level: float, rng: np.random.Generator) -> dict[str, float]:
    """Each parameter × (1 + level · U(−1, 1)), drawn in sorted-name order from ``rng``.

    Args:
        level: relative noise level in [0, 1).
    """
    if not 0.0 <= level < 1.0:
        raise ValueError(f"param_noise must be in [0, 1), got {level}")
    names = sorted(params)
    factors = 1.0 + level * rng.uniform(-1.0, 1.0, len(names))
    return {name: params[name] * float(f) for name, f in zip(names, factors, strict=True)}


def load_params_file(path: str | Path) -> dict[str, Any]:
    """A calibration record (JSON): ``{"params": {...}, "loss": ..., ...}``."""
    record = json.loads(Path(path).read_text())
    if not isinstance(record.get("params"), dict):
        raise ValueError(f"{path}: no 'params' mapping in this file")
    return record


def save_params_file(path: str | Path, record: dict[str, Any]) -> Path:
    """Write a calibration record as indented JSON; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return path
