"""``--policy FILE`` loads a policy file (or the one beside a card given for it) or refuses
it in one line naming the file and the fix, exit status 2, before any env is built: a
broken or incomplete card, a checkpoint, a pickle (never unpickled), a baseline's card."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path

import gymnasium as gym
import pytest

from softproxy_bench import cli, registry
from softproxy_bench.cli.policies import card_problem

POLICY = registry.load_agent("sb3-ppo").shipped()["Trunk-Proxy-v0"]
CARD = json.loads(POLICY.with_suffix(".json").read_text())


class _Unpickled:
    """Makes the folder ``marker`` if it is ever unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.mkdir, (str(self.marker),)


def _policy(folder: Path, card: str | None = None, name: str = "policy") -> Path:
    """A copy of the shipped Trunk policy in ``folder``, with ``card`` as its card's text."""
    path = folder / f"{name}.npz"
    shutil.copy(POLICY, path)
    path.with_suffix(".json").write_text(json.dumps(CARD) if card is None else card)
    return path


def _card(**fields) -> str:
    return json.dumps({**CARD, **fields})


def _zip(path: Path, members: list[str]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for member in members:
            archive.writestr(member, b"\0")
    return path


def _sb3_checkpoint(folder: Path) -> Path:
    run = folder / "run"
    (run / "checkpoints").mkdir(parents=True)
    _policy(run)  # what training exported beside its checkpoints
    members = ["data", "policy.pth", "pytorch_variables.pth", "_stable_baselines3_version"]
    return _zip(run / "checkpoints" / "ppo_2048_steps.zip", members)


def _empty_policy(folder: Path) -> Path:
    path = _policy(folder)
    path.write_bytes(b"")
    return path


def _card_alone(folder: Path) -> Path:
    path = _policy(folder)
    path.unlink()
    return path.with_suffix(".json")


def _pickle(folder: Path) -> Path:
    path = _policy(folder, name="stats")  # a valid card beside it: refused all the same
    path.write_bytes(pickle.dumps(_Unpickled(folder / "unpickled")))
    return path


#: name → (makes the --policy file in a folder, what the error line must say).
CASES = {
    "empty card": (lambda d: _policy(d, ""), ["policy.json", "no valid JSON", "restore"]),
    "broken card": (lambda d: _policy(d, '{"agent": '), ["policy.json", "no valid JSON"]),
    "card no object": (lambda d: _policy(d, "[1, 2]"), ["policy.json", "not a JSON object"]),
    "card lacks fields": (
        lambda d: _policy(d, '{"agent": "sb3-ppo"}'),
        ["policy.json", "lacks env_id", "restore the .json card"],
    ),
    "card mistyped": (
        lambda d: _policy(d, _card(observation_shape="53", timesteps=True)),
        ["policy.json", "observation_shape='53' (want list[int])", "timesteps=True (want int)"],
    ),
    "empty policy": (
        _empty_policy,
        ["policy.npz is not a policy file but an empty file", "pass the .npz"],
    ),
    "card without npz": (
        _card_alone,
        ["policy.json is a card without its policy file", "policy.npz"],
    ),
    "sb3 checkpoint": (
        _sb3_checkpoint,
        ["ppo_2048_steps.zip", "Stable-Baselines3 checkpoint", "e.g. ", "run/policy.npz"],
    ),
    "torch checkpoint": (
        lambda d: _zip(d / "model_10.pt", ["model_10/data.pkl", "model_10/version"]),
        ["model_10.pt", "PyTorch checkpoint", "pass the .npz"],
    ),
    "pickle": (_pickle, ["stats.npz", "a pickle", "never loaded", "pass the .npz"]),
    "scripted card": (
        lambda d: _policy(d, _card(agent="scripted")),
        ["policy.npz", "'scripted'", "reads no policy file", "use --agent scripted"],
    ),
    "random card given as json": (
        lambda d: _policy(d, _card(agent="random")).with_suffix(".json"),
        ["policy.json", "'random'", "use --agent random"],
    ),
    "unknown agent": (
        lambda d: _policy(d, _card(agent="nope")),
        ["policy.npz", "'nope'", "not installed", "sb3-ppo"],
    ),
}


def _boom(*args, **kwargs):
    raise AssertionError("an env was built")


def _one_line(command: str, capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and captured.out == "", captured.err
    assert lines[0].startswith(f"softproxy {command}: error: --policy ")
    return lines[0]


@pytest.mark.parametrize("command", ["evaluate", "rollout"])
@pytest.mark.parametrize("case", CASES)
def test_a_bad_policy_file_is_refused_in_one_line(case, command, tmp_path, monkeypatch, capsys):
    make, names = CASES[case]
    path = make(tmp_path)
    monkeypatch.setattr(gym, "make", _boom)
    assert cli.main([command, "Trunk-Proxy-v0", "--policy", str(path)]) == 2
    line = _one_line(command, capsys)
    assert f"--policy {path}" in line
    for name in names:
        assert name in line
    assert not (tmp_path / "unpickled").exists()


@pytest.mark.parametrize(
    ("case", "fix"),
    [
        ("broken card", "restore"),
        ("pickle", "never loaded"),
        ("scripted card", "--policy scripted"),
    ],
)
def test_transfer_refuses_the_same_files(case, fix, tmp_path, monkeypatch, capsys):
    path = CASES[case][0](tmp_path)
    monkeypatch.setattr(gym, "make", _boom)
    assert cli.main(["transfer", "Trunk-Transfer-v0", "--policy", str(path)]) == 2
    line = _one_line("transfer", capsys)
    assert f"--policy {path}" in line and fix in line
    assert not (tmp_path / "unpickled").exists()


def test_a_card_given_for_its_policy_file_plays_the_file(tmp_path, capsys):
    path = _policy(tmp_path)
    argv = ["evaluate", "Trunk-Proxy-v0", "--policy", str(path.with_suffix(".json"))]
    assert cli.main([*argv, "--episodes", "1"]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1]
    assert row.startswith(f"| sb3-ppo ({path}) | Trunk-Proxy-v0 |")


def test_a_network_that_makes_no_policy_is_refused_in_one_line(tmp_path, capsys):
    card = _card(network={**CARD["network"], "activation": "swish"})
    path = _policy(tmp_path, card)
    assert cli.main(["evaluate", "Trunk-Proxy-v0", "--policy", str(path)]) == 2
    line = _one_line("evaluate", capsys)
    assert f"--policy {path} does not load" in line and "'swish'" in line


def test_every_shipped_card_passes_the_checks():
    for name in registry.agents():
        for path in getattr(registry.load_agent(name), "shipped", dict)().values():
            assert card_problem(json.loads(path.with_suffix(".json").read_text())) is None
