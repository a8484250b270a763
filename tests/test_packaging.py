"""The wheel carries the package data, and an install of it loads that data by itself.

A wheel is built from a copy of the checkout (the files git would check out, so that the
build writes no ``build/`` or egg-info into the repository) and must hold every module and
every file git tracks under ``tasks/params/`` and ``agents/policies/``, and the LICENSE.
Installed with ``pip install --target`` and imported from outside the repository, the
package must find its calibrated parameters, the FEM references they were fitted to and
its shipped policies through its own loaders, in the install, not in the checkout.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Package data: folder in the repository -> folder in the wheel.
DATA = {
    "tasks/params": "softproxy_bench/tasks/params",
    "agents/policies": "softproxy_bench/agents/policies",
}
# Code: folder in the repository -> package folder in the wheel (pyproject's package-dir).
CODE = {
    "softproxy_bench": "softproxy_bench",
    "backends": "softproxy_bench/backends",
    "tasks": "softproxy_bench/tasks",
    "agents": "softproxy_bench/agents",
}
# Left out of a copy made without git: what .gitignore keeps out of a checkout.
IGNORED = (".git", ".venv", "build", "dist", "out", "runs", "*.egg-info", "__pycache__", ".*_cache")


def _git(*args: str) -> list[str] | None:
    """The paths ``git ls-files args`` lists, or None without git or a work tree."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        return None
    done = subprocess.run(["git", "ls-files", "-z", *args], cwd=ROOT, capture_output=True)
    return [p for p in done.stdout.decode().split("\0") if p] if done.returncode == 0 else None


def _data_files(folder: str) -> list[str]:
    """Files under ``folder`` (relative to it) that git tracks; without git, those there."""
    tracked = _git("--", folder)
    if tracked is not None:
        return sorted(Path(line).relative_to(folder).as_posix() for line in tracked)
    base = ROOT / folder
    return sorted(p.relative_to(base).as_posix() for p in base.rglob("*") if p.is_file())


def _copy_checkout(target: Path) -> Path:
    """The repository's files as a checkout has them (tracked and untracked, not the
    ignored), copied to ``target``."""
    listed = _git("--cached", "--others", "--exclude-standard")
    if listed is None:
        shutil.copytree(ROOT, target, ignore=shutil.ignore_patterns(*IGNORED))
        return target
    for name in listed:
        source = ROOT / name
        if source.is_file():  # a tracked file deleted in the work tree is left out
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / name)
    return target


def _run(*args: str) -> subprocess.CompletedProcess:
    done = subprocess.run(args, capture_output=True, text=True)
    assert done.returncode == 0, f"{args[:4]} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


CHECK = textwrap.dedent(
    """
    import inspect, os, sys
    import gymnasium as gym
    import numpy as np

    site = os.path.realpath(sys.argv[1])

    def installed(path):
        return os.path.realpath(path).startswith(site + os.sep)

    import softproxy_bench
    from softproxy_bench import calibration, registry
    from softproxy_bench.params import apply_params, load_params_file

    assert installed(softproxy_bench.__file__), softproxy_bench.__file__
    for name in ("trunk", "multigait"):
        task = registry.load_task(name)()
        assert installed(inspect.getfile(type(task))), inspect.getfile(type(task))
        for backend in registry.backend_names("proxy", task.design):
            path = task.params_file(backend)
            assert installed(path) and path.is_file(), path
            record = load_params_file(path)
            apply_params(task.design, record["params"])
            for key, held_out in (("reference", False), ("validation_reference", True)):
                where = calibration.reference_file(task, held_out=held_out)
                assert installed(where) and where.name == record[key], (where, record[key])
                reference = calibration.load_reference(where)
                assert len(reference.times) == len(reference.surface) > 0, where
                assert calibration.reference_digest(reference) == record[key + "_sha256"]
    env = gym.make("Trunk-Proxy-v0")
    _, info = env.reset(seed=0)
    assert installed(info["params_source"]), info["params_source"]
    shipped = registry.load_agent("sb3-ppo").shipped()
    assert shipped and all(installed(path) for path in shipped.values()), shipped
    for env_id in shipped:
        env = gym.make(env_id)
        obs, _ = env.reset(seed=0)
        action = registry.load_agent("sb3-ppo").policy(env)(obs)
        assert env.action_space.contains(np.asarray(action, np.float32)), (env_id, action)
    print("loaded from", site)
    """
)


def test_the_wheel_ships_the_package_data_and_an_install_loads_it(tmp_path):
    source = _copy_checkout(tmp_path / "source")
    wheels = tmp_path / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q"]
    _run(*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(source))
    (wheel,) = wheels.glob("softproxy_bench-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())

    for folder, packaged in DATA.items():
        files = _data_files(folder)
        assert files, f"nothing tracked under {folder}"
        missing = [name for name in files if f"{packaged}/{name}" not in names]
        assert not missing, f"{wheel.name} lacks {folder}/: {missing}"
    # Every module, a subpackage's too: pyproject lists its packages by hand.
    for folder, packaged in CODE.items():
        modules = [name for name in _data_files(folder) if name.endswith(".py")]
        missing = [name for name in modules if f"{packaged}/{name}" not in names]
        assert not missing, f"{wheel.name} lacks modules of {folder}/: {missing}"
    dist_info = next(name.split("/")[0] for name in names if ".dist-info/" in name)
    assert any(name.startswith(f"{dist_info}/") and name.endswith("/LICENSE") for name in names), (
        f"{wheel.name} has no LICENSE in {dist_info}"
    )

    site = tmp_path / "site"
    _run(*pip, "install", "--no-deps", "--no-compile", "--target", str(site), str(wheel))
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    done = subprocess.run(
        [sys.executable, "-c", CHECK, str(site)],
        cwd=outside,
        env=env,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"loaded from {os.path.realpath(site)}" in done.stdout
