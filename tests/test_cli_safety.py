"""The command line keeps out of the installed package unless told (calibrate's --ship),
refuses bad input in one line before any expensive work, runs the scripted agent on a FEM
ID, and envs say which parameter record they loaded."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import gymnasium as gym
import pytest
from softproxy_bench.tasks.trunk import CubePush

import softproxy_bench  # noqa: F401
from softproxy_bench import calibration, cli

SHIPPED = CubePush().params_file("mujoco")  # the installed package's record
REFERENCE = calibration.reference_file(CubePush())
VALIDATION = calibration.reference_file(CubePush(), held_out=True)
PROXY_POLICY = cli.registry.load_agent("sb3-ppo").shipped()["Trunk-Proxy-v0"]


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


@pytest.fixture
def shipped_in(tmp_path, monkeypatch):
    """The Trunk task with its shipped place moved to ``tmp_path/shipped`` (holding copies
    of the real record and references), and the working directory ``tmp_path/work``: a
    calibration that wrongly ships writes there, never into the package."""
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    shutil.copy(SHIPPED, shipped)
    shutil.copy(REFERENCE, shipped)
    shutil.copy(VALIDATION, shipped)

    class Trunk(CubePush):
        def params_file(self, backend: str) -> Path:
            return shipped / f"{self.robot}-{backend}.json"

    monkeypatch.setattr(cli.registry, "load_task", lambda name: Trunk)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    package = _digests(SHIPPED.parent)
    yield shipped
    assert _digests(SHIPPED.parent) == package  # the real package is never written


CALIBRATE = ["calibrate", "Trunk", "--trials", "2", "--sampler", "tpe", "--no-progress"]
CALIBRATE += ["--reference", str(REFERENCE), "--validation", str(VALIDATION)]


def test_calibrate_writes_under_the_working_directory_by_default(shipped_in, capsys):
    before = _digests(shipped_in)
    assert cli.main(CALIBRATE) == 0
    out = Path("calibration")
    assert (out / "Trunk-mujoco.json").is_file() and (out / "Trunk-mujoco.png").is_file()
    assert (out / "Trunk-fem-reference.npz").is_file()
    assert (out / "Trunk-fem-validation.npz").is_file()
    assert _digests(shipped_in) == before
    assert f"parameters {out / 'Trunk-mujoco.json'}" in capsys.readouterr().out


def test_calibrate_ship_writes_the_shipped_record(shipped_in):
    before = _digests(shipped_in)
    assert cli.main([*CALIBRATE, "--ship"]) == 0
    after = _digests(shipped_in)
    assert after["Trunk-mujoco.json"] != before["Trunk-mujoco.json"]
    assert "Trunk-mujoco.png" in after
    assert not Path("calibration").exists()


def test_revalidate_writes_to_out_by_default_and_ships_with_ship(shipped_in):
    before = _digests(shipped_in)
    assert cli.main(["calibrate", "Trunk", "--revalidate", "checked"]) == 0
    record = calibration.load_params_file(Path("calibration") / "Trunk-mujoco.json")
    assert record["note"] == "checked"
    assert _digests(shipped_in) == before
    assert cli.main(["calibrate", "Trunk", "--revalidate", "shipped", "--ship"]) == 0
    assert calibration.load_params_file(shipped_in / "Trunk-mujoco.json")["note"] == "shipped"


def _boom(*args, **kwargs):
    raise AssertionError("expensive work started before the input was checked")


#: (argv, what its error line must name: the input and the fix).
BAD_INPUT = [
    (["rollout", "Foo-v0"], ["'Foo-v0'", "Trunk-Proxy-v0"]),
    (["rollout", "Trunk-Proxy-v0", "--backend", "nope"], ["--backend 'nope'", "mujoco"]),
    (["rollout", "Trunk-Transfer-v0"], ["Trunk-Transfer-v0", "softproxy transfer"]),
    (["evaluate", "Foo-v0"], ["'Foo-v0'", "Trunk-Proxy-v0"]),
    (["evaluate", "Trunk-Proxy-v0", "--backend", "fem"], ["--backend 'fem'", "pybullet"]),
    (["evaluate", "Trunk-FEM-v0", "--backend", "mujoco"], ["--backend 'mujoco'", "'fem'"]),
    (["evaluate", "Trunk-Proxy-v0", "--agent", "nope"], ["--agent 'nope'", "scripted"]),
    (["evaluate", "Trunk-Proxy-v0", "--policy", "{missing}"], ["--policy", "no such file"]),
    (["evaluate", "Trunk-FEM-v0"], ["Trunk-FEM-v0", "--agent", "--policy"]),
    (["evaluate", "Trunk-FEM-v0", "--agent", "sb3-ppo"], ["sb3-ppo", "--policy PATH"]),
    (["train", "Foo-v0"], ["'Foo-v0'", "Trunk-Proxy-v0"]),
    (["train", "Trunk-Proxy-v0", "--backend", "nope"], ["--backend 'nope'", "mujoco"]),
    (["train", "Trunk-Proxy-v0", "--agent", "nope"], ["--agent 'nope'", "sb3-ppo"]),
    (["train", "Trunk-Proxy-v0", "--agent", "scripted"], ["--agent 'scripted'", "sb3-ppo"]),
    (["train", "Trunk-FEM-v0"], ["Trunk-FEM-v0", "Trunk-Proxy-v0", "Trunk-Transfer-v0"]),
    (["transfer", "Foo-v0"], ["'Foo-v0'", "Trunk-Transfer-v0"]),
    (["transfer", "Trunk-Transfer-v0", "--policy", "{missing}"], ["--policy", "scripted"]),
    (["calibrate", "Nope"], ["'Nope'", "Trunk"]),
    (["calibrate", "Trunk", "--backend", "fem"], ["--backend 'fem'", "mujoco", "pybullet"]),
    (["calibrate", "Trunk", "--reference", "{missing}"], ["--reference", "no such file"]),
]


@pytest.mark.parametrize(
    ("argv", "names"), BAD_INPUT, ids=[" ".join(argv) for argv, _ in BAD_INPUT]
)
def test_bad_input_is_one_line_before_any_env_or_reference(
    argv, names, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # a command that got past its checks writes here (runs/)
    monkeypatch.setattr(gym, "make", _boom)
    monkeypatch.setattr(calibration, "fem_reference", _boom)
    monkeypatch.setattr(calibration, "calibrate", _boom)
    monkeypatch.setattr(calibration, "revalidate", _boom)
    argv = [a.format(missing=tmp_path / "missing.npz") for a in argv]
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and captured.out == "", captured.err
    assert lines[0].startswith(f"softproxy {argv[0]}: error: ")
    for name in names:
        assert name in lines[0]


def test_calibrate_ship_and_out_exclude_each_other(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["calibrate", "Trunk", "--ship", "--out", "x"])
    assert exit_.value.code == 2
    assert "--ship" in capsys.readouterr().err.splitlines()[-1]


def test_a_proxy_policy_on_a_fem_id_is_refused_with_the_transfer_command(capsys):
    argv = ["evaluate", "Trunk-FEM-v0", "--policy", str(PROXY_POLICY), "--episodes", "1"]
    assert cli.main(argv) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "action shape (5,)" in line and "softproxy transfer Trunk-Transfer-v0" in line


def test_scripted_agent_runs_on_the_trunk_fem_id(monkeypatch, capsys):
    """Its push in the proxy's layout drives the FEM through the configuration command
    (two env steps: the FEM takes about a second each)."""
    monkeypatch.setattr(gym.registry["Trunk-FEM-v0"], "max_episode_steps", 2)
    argv = ["evaluate", "Trunk-FEM-v0", "--agent", "scripted", "--episodes", "1"]
    assert cli.main(argv) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1]
    assert "| scripted (configuration command) | Trunk-FEM-v0 | fem |" in row
    assert row.endswith("| 2.0 |")  # both steps ran


def test_trunk_push_refuses_the_fem_actuation_layout():
    env = gym.make("Trunk-FEM-v0")
    with pytest.raises(ValueError, match="command='configuration'"):
        cli.registry.load_agent("scripted").policy(env)
    env.close()


def test_reset_info_names_the_parameter_record(tmp_path):
    def source(**kwargs) -> str:
        env = gym.make("Trunk-Proxy-v0", **kwargs)
        info = env.reset(seed=0)[1]
        env.close()
        return info["params_source"]

    assert SHIPPED.is_file() and source() == str(SHIPPED)
    assert source(params="nominal") == "nominal"
    copy = Path(shutil.copy(SHIPPED, tmp_path / "mine.json"))
    assert source(params=copy) == str(copy)
    assert source(params={"friction": 0.5}) == f"given over {SHIPPED}"
    assert source(params=copy, param_noise=0.05, noise_seed=1) == str(copy)
