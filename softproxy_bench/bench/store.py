"""The results store: one JSON record per finished run, written atomically.

A record lands at ``{out}/runs/{run_id}.json`` only once its run has finished: it is
written to a temporary file beside it and moved over with ``os.replace``, so a record is
whole or absent. A temporary file left by a killed writer, a record that is no valid JSON
or lacks a field, and one whose configuration is not the run's are *not finished*: the
runner reports each by name and redoes the run.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

__all__ = [
    "RECORD_FORMAT",
    "Problem",
    "check_record",
    "git_commit",
    "machine",
    "package_versions",
    "read_record",
    "read_records",
    "record_path",
    "stray_temporaries",
    "write_record",
]

RECORD_FORMAT = 1
#: Fields every record has (what :func:`check_record` asks for).
REQUIRED = ("format", "run_id", "config", "seeds", "versions", "commit", "machine")
REQUIRED += ("wall_time_s", "stage_wall_s", "metrics", "series")
#: Distributions whose versions a record carries, where installed.
DISTRIBUTIONS = (
    "softproxy-bench",
    "numpy",
    "mujoco",
    "pybullet",
    "gymnasium",
    "torch",
    "stable-baselines3",
)
_TEMP_SUFFIX = ".partial"


@dataclass(frozen=True)
class Problem:
    """A file in the store that is no finished record, and why."""

    path: Path
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


def record_path(out: Path, run_id: str) -> Path:
    return Path(out) / "runs" / f"{run_id}.json"


def write_record(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` to ``path`` whole or not at all (temp file + ``os.replace``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=_TEMP_SUFFIX)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(record, f, indent=1)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())  # the data is on disk before the name points to it
        os.replace(temp, path)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise


def check_record(data: Any, path: Path) -> str | None:
    """What makes ``data`` (a record read from ``path``) no finished record, or None."""
    if not isinstance(data, dict):
        return f"is not a JSON object but {type(data).__name__}"
    missing = [key for key in REQUIRED if key not in data]
    if missing:
        return f"lacks {', '.join(missing)}"
    if data["format"] != RECORD_FORMAT:
        return f"has format {data['format']!r}, this runner writes {RECORD_FORMAT}"
    if data["run_id"] != path.stem:
        return f"holds run {data['run_id']!r}, not {path.stem!r}"
    return None


def read_record(
    path: Path, same_config: Callable[[dict[str, Any]], bool] | None = None
) -> dict[str, Any] | Problem:
    """The finished record at ``path``, or the :class:`Problem` with it; with
    ``same_config``, a record whose configuration it refuses is a problem too (the suite
    changed since)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        return Problem(path, f"is no valid JSON ({err})")
    reason = check_record(data, path)
    if reason is None and same_config is not None and not same_config(data["config"]):
        reason = "was run with another configuration"
    return data if reason is None else Problem(path, reason)


def read_records(out: Path) -> tuple[list[dict[str, Any]], list[Problem]]:
    """Every finished record under ``out/runs`` (sorted by name) and the problems found,
    stray temporary files among them."""
    records, problems = [], [Problem(p, "is a partial record") for p in stray_temporaries(out)]
    for path in sorted((Path(out) / "runs").glob("*.json")):
        found = read_record(path)
        (problems if isinstance(found, Problem) else records).append(found)
    return records, problems


def stray_temporaries(out: Path) -> list[Path]:
    """Temporary files a killed writer left under ``out/runs``."""
    return sorted((Path(out) / "runs").glob(f".*{_TEMP_SUFFIX}"))


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`DISTRIBUTIONS` (read from metadata: nothing imported)."""
    found = {}
    for name in DISTRIBUTIONS:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            continue
    return found


@functools.cache
def git_commit() -> str:
    """The checkout's commit (``git rev-parse HEAD`` beside this package), else "unknown"."""
    try:
        done = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip() or "unknown"


def machine() -> dict[str, Any]:
    """Where a run ran: platform, processor architecture, Python, CPU count."""
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
    }
