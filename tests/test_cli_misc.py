"""Small user-facing fixes: ``softproxy --version``, ``softproxy list`` naming agents and
shipped policies, no pybullet banner, a clear error from a closed pybullet simulation and
a real-time factor printed with significant digits."""

from __future__ import annotations

import os
import subprocess
import sys
import types
from importlib import metadata, resources

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.backends.pybullet import builder as pybullet_builder

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench import cli, evaluation, registry
from softproxy_bench.cli import rollout as cli_rollout
from softproxy_bench.cli.common import significant


def test_version_prints_the_installed_distribution(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out == f"softproxy {metadata.version('softproxy-bench')}\n"


def test_list_names_every_agent_and_shipped_policy(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    agents = out.split("Agents:\n")[1].split("Shipped policies")[0]
    for name in registry.agents():
        assert f"  {name} " in agents
    folder = resources.files("softproxy_bench.agents") / "policies"
    shipped = sorted(str(p) for p in folder.iterdir() if p.name.endswith(".npz"))
    assert shipped  # the package ships policies: the loop below checks something
    lines = out.split("Shipped policies")[1].splitlines()
    for path in shipped:
        card = evaluation.PolicyCard.load(path)
        line = next((line for line in lines if line.endswith(path)), "")
        assert line.split()[0] == card.env_id, out
        assert f"agent={card.agent} " in line and f"timesteps={card.timesteps} " in line


def test_importing_the_pybullet_backend_prints_no_banner():
    # A fresh interpreter: pybullet prints its banner only on the first import.
    code = (
        "import sys, softproxy_bench; from softproxy_bench import registry; "
        "assert 'pybullet' in registry.backends() and 'pybullet' in sys.modules"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert "build time" not in run.stdout + run.stderr


def _fd_identity(fd: int) -> tuple[int, int]:
    stat = os.fstat(fd)
    return stat.st_dev, stat.st_ino


def test_quiet_silences_c_output_and_restores_it_when_the_import_fails(capfd):
    before = _fd_identity(1), _fd_identity(2)
    with pytest.raises(ImportError), pybullet_builder._quiet(1, 2):
        os.write(1, b"hidden out\n")
        os.write(2, b"hidden err\n")
        import not_a_module_softproxy  # noqa: F401  (a failing import still raises)
    assert (_fd_identity(1), _fd_identity(2)) == before
    os.write(2, b"shown\n")
    captured = capfd.readouterr()
    assert "hidden" not in captured.out + captured.err and "shown" in captured.err


def test_a_closed_pybullet_env_refuses_further_calls_clearly():
    env = gym.make("Trunk-Proxy-v0", backend="pybullet")
    env.reset(seed=0)
    sim = env.unwrapped.simulation
    sim.skeleton_points()  # cached: close() must drop it, not serve a stale state
    env.close()
    calls = {
        "step": lambda: env.step(env.action_space.sample()),
        "reset": lambda: env.reset(seed=1),
        "actuate": lambda: sim.actuate(np.zeros(5)),
        "skeleton_points": sim.skeleton_points,
        "object_pose": lambda: sim.object_pose("cube"),
    }
    for name, call in calls.items():
        with pytest.raises(RuntimeError, match="pybullet simulation was closed"):
            call()
            pytest.fail(f"{name} ran on a closed simulation")
    env.close()  # idempotent


def test_rollout_prints_a_slow_rtf_with_significant_digits(monkeypatch, capsys):
    # A clock that advances 1000 s per reading: one 0.3 s step has RTF 3e-4 ("0.0" before).
    clock = iter(range(0, 10**6, 1000))
    monkeypatch.setattr(
        cli_rollout, "time", types.SimpleNamespace(perf_counter=lambda: next(clock))
    )
    assert cli.main(["rollout", "Trunk-Proxy-v0", "--steps", "1"]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("RTF"))
    control_dt = registry.load_task("trunk").control_dt
    assert float(line.split()[1]) == pytest.approx(control_dt / 1000, rel=1e-2), line


@pytest.mark.parametrize(
    ("value", "text"),
    [(0.0123456, "0.0123"), (0.79, "0.790"), (15.34, "15.3"), (1534.6, "1535"), (0.0, "0")],
)
def test_significant_keeps_three_digits_in_fixed_point(value: float, text: str):
    assert significant(value) == text
