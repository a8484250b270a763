"""The benchmark runner: suites as data, records, resuming after a kill, corrupt records,
the leaderboard and the executors. One tiny suite (the Trunk, 1 proxy goal, 1 FEM env
step) built from the same dataclasses as the shipped suites."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from softproxy_bench import cli
from softproxy_bench.bench import SUITES, AgentSpec, Budget, ProxyVariant, Suite, store
from softproxy_bench.bench.executor import plan
from softproxy_bench.bench.suite import CALIBRATED_MUJOCO, Grid, degraded

TINY = Suite(
    name="tiny",
    grids=(
        Grid(
            robots=("Trunk",),
            variants=(CALIBRATED_MUJOCO, *degraded((0.1,), (3,))),
            agents=(AgentSpec("sb3-ppo"), AgentSpec("random")),
        ),
    ),
    budget=Budget(
        eval_episodes=1,
        transfer_episodes=1,
        transfer_steps=1,
        speed_steps=2,
        speed_repeats=1,
        speed_fem_steps=1,
    ),
    measurements=("speed", "calibration"),
)


#: A proxy variant whose runs fail on their first environment.
BROKEN = ProxyVariant("no-backend", backend="no-such-backend")
#: Record keys that differ between two runs of one configuration: the wall times (the
#: run's, its stages', an episode's and its real-time factor) and the commit (a checkout
#: can move on between the two).
VOLATILE = frozenset({"wall_time_s", "stage_wall_s", "wall_s", "rtf", "commit"})


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def comparable(value):
    """``value`` (a record or a part of one) without its :data:`VOLATILE` keys, at any depth."""
    if isinstance(value, dict):
        return {k: comparable(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [comparable(v) for v in value]
    return value


def results_tables(markdown: str) -> list[str]:
    """The results tables of a leaderboard (the wall-time tables differ run to run)."""
    header = r"^\| variant \| agent \| seed \| proxy success"
    return re.findall(header + r".*?(?=\n\n|\Z)", markdown, re.S | re.M)


def digests(folder: Path) -> dict[str, tuple[int, str]]:
    """(mtime in ns, SHA-256) of every record under ``folder/runs``."""
    return {
        path.name: (path.stat().st_mtime_ns, hashlib.sha256(path.read_bytes()).hexdigest())
        for path in sorted((folder / "runs").glob("*.json"))
    }


@pytest.fixture(scope="module")
def suite_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("suite") / "tiny.json"
    path.write_text(json.dumps(TINY.as_dict()))
    return path


def bench_argv(suite_file: Path, out: Path) -> list[str]:
    """``softproxy bench``'s arguments on the suite file, no progress bars."""
    return ["bench", "--suite", str(suite_file), "--out", str(out), "--no-progress"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory, suite_file) -> Path:
    """The tiny suite run uninterrupted through the command line."""
    out = tmp_path_factory.mktemp("uninterrupted")
    assert cli.main(bench_argv(suite_file, out)) == 0
    return out


@pytest.fixture(scope="module")
def on_ray(tmp_path_factory, suite_file) -> Path:
    """The tiny suite run as Ray tasks on a local Ray of 2 CPUs, through the command line."""
    pytest.importorskip("ray")
    out = tmp_path_factory.mktemp("on_ray")
    assert cli.main([*bench_argv(suite_file, out), "--executor", "ray", "--workers", "2"]) == 0
    return out


def bench_command(suite_file: Path, out: Path) -> list[str]:
    """``softproxy bench`` on the suite file, as a command line of its own process."""
    return [sys.executable, "-m", "softproxy_bench.cli", *bench_argv(suite_file, out)]


def test_the_suite_runs_end_to_end_into_a_table_and_a_plot(finished):
    assert sorted(p.stem for p in (finished / "runs").glob("*.json")) == sorted(
        run.run_id for run in TINY.units()
    )
    markdown = (finished / "leaderboard.md").read_text()
    assert markdown.startswith(f"Records: {len(TINY.units())} runs and measurements of suite tiny.")
    (table,) = results_tables(markdown)
    rows = table.splitlines()[2:]
    assert len(rows) == len(TINY.runs())
    assert any(row.startswith("| noise10%-s3 | random | 0 |") for row in rows)
    assert "Wall times" in markdown
    png = (finished / "leaderboard.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000


def test_the_wall_times_name_each_records_commit(finished):
    """A suite resumed across code changes holds records of several commits: each row of
    the wall-time table names its own."""
    from softproxy_bench.bench import leaderboard

    records = [json.loads(p.read_text()) for p in sorted((finished / "runs").glob("*.json"))]
    run_ids = [run.run_id for run in TINY.runs()]
    first_run = next(i for i, r in enumerate(records) if r["run_id"] == run_ids[0])
    others = {r["commit"][:10] for r in records if r["run_id"] in run_ids[1:]}
    records[first_run] = dict(records[first_run], commit="0123456789" + "a" * 30)
    walls = leaderboard.markdown(records).split("Wall times")[1].split("\n\n")[1]
    commits = [row.split("|")[-2].strip() for row in walls.splitlines()[2:]]
    assert len(commits) == len(run_ids)
    assert commits.count("0123456789") == 1
    assert set(commits) - {"0123456789"} == others


def test_the_measurements_give_the_speed_table_and_the_shipped_calibration_errors(finished):
    from softproxy_bench import registry
    from softproxy_bench.params import load_params_file

    speed = read(store.record_path(finished, "Trunk-speed"))["metrics"]["speed"]
    assert {(r["env_id"], r["backend"]) for r in speed} == {
        ("Trunk-Proxy-v0", "mujoco"),
        ("Trunk-Proxy-v0", "pybullet"),
        ("Trunk-FEM-v0", "fem"),
    }
    assert all(len(r["rtf"]) == 3 and all(v > 0 for v in r["rtf"]) for r in speed)
    rows = read(store.record_path(finished, "Trunk-calibration"))["metrics"]["calibration"]
    assert [r["variant"] for r in rows] == [v.name for v in TINY.variants]
    # The calibrated proxy against the references its record was fitted to reproduces the
    # record's own errors; the noise-degraded copy is another proxy.
    task = registry.load_task("trunk")()
    shipped = load_params_file(task.params_file("mujoco"))
    for key in ("optimization_error", "validation_error"):
        assert rows[0][key] == pytest.approx(shipped[key], rel=1e-6)
        assert rows[1][key] != pytest.approx(shipped[key], rel=1e-3)
    markdown = (finished / "leaderboard.md").read_text()
    assert "| Trunk-FEM-v0 | fem |" in markdown and "0.22 / 0.49 / 0.72" in markdown
    percent = 100 * shipped["validation_error"] / task.characteristic_length
    assert "| calibrated-mujoco | mujoco |" in markdown and f"({percent:.1f} %)" in markdown


def test_the_by_goal_table_gives_each_goals_final_outcomes_over_the_policies(finished):
    records = [read(store.record_path(finished, run.run_id)) for run in TINY.runs()]
    acting = [r for r in records if r["config"]["agent"]["name"] != "random"]
    (seed,) = {episode["seed"] for r in acting for episode in r["series"]}
    fem = sorted(r["series"][0]["fem"]["distance"][-1] for r in acting)
    proxy = sorted(r["series"][0]["proxy"]["distance"][-1] for r in acting)
    assert len(fem) == 2  # the shipped policy on both variants; random actions left out
    markdown = (finished / "leaderboard.md").read_text()
    row = (
        f"| {seed} | 2 | {1000 * (fem[0] + fem[1]) / 2:.2f} | {1000 * fem[0]:.2f}–"
        f"{1000 * fem[1]:.2f} | {1000 * (proxy[0] + proxy[1]) / 2:.2f} |"
    )
    assert row in markdown


def test_records_carry_config_seeds_versions_commit_machine_and_series(finished):
    for config in TINY.runs():
        record = json.loads(store.record_path(finished, config.run_id).read_text())
        assert record["config"] == config.as_dict()
        assert record["seeds"]["run"] == config.seed
        assert record["seeds"]["noise"] == config.variant.noise_seed
        assert record["seeds"]["transfer_episodes"] == [10_000]
        assert {"numpy", "mujoco", "pybullet", "gymnasium"} <= set(record["versions"])
        assert record["commit"] == "unknown" or re.fullmatch(r"[0-9a-f]{40}", record["commit"])
        assert record["machine"]["cpu_count"] == os.cpu_count()
        assert record["wall_time_s"] > record["stage_wall_s"]["transfer"] > 0
        (episode,) = record["series"]
        for role in ("proxy", "fem"):  # the reset and the one env step
            assert len(episode[role]["sim_time"]) == len(episode[role]["distance"]) == 2
        assert len(episode["fem"]["tracking_error"]) == 2
        fem = record["metrics"]["fem"]
        assert fem["episodes"] == 1 and 0 <= fem["gap"] < 1
        (played,) = record["metrics"]["transfer_episodes"]
        assert fem["mean_return"] == played["fem"]["return"] and math.isfinite(fem["mean_return"])
        assert fem["proxy_mean_return"] == played["proxy"]["return"]


def test_a_learned_run_gets_a_frugality_row_and_a_partial_suite_says_so(finished):
    from softproxy_bench.bench import leaderboard

    record = read(store.record_path(finished, TINY.runs()[0].run_id))
    record["config"]["agent"]["timesteps"] = 1000
    record["config"]["suite"] = "paper"
    record["stage_wall_s"]["train"] = 12.0
    markdown = leaderboard.markdown([record])
    total = len(SUITES["paper"].units())
    assert markdown.startswith(
        f"Records: 1 of the paper suite's {total} runs and measurements (partial)."
    )
    transfer = round(record["stage_wall_s"]["transfer"])
    row = f"| calibrated-mujoco | sb3-ppo (1000 steps) | 0 | 1000 | 12 | {transfer} |"
    assert row in markdown.split("Frugality")[1]


def test_a_killed_runner_keeps_finished_runs_and_resumes_to_the_same_table(
    tmp_path, suite_file, finished
):
    out = tmp_path / "killed"
    runner = subprocess.Popen(bench_command(suite_file, out), stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not list((out / "runs").glob("*.json")):
        assert runner.poll() is None, "the runner ended before its first record"
        assert time.monotonic() < deadline, "no record within 300 s"
        time.sleep(0.05)
    runner.send_signal(signal.SIGKILL)
    runner.wait()
    kept = digests(out)
    assert 1 <= len(kept) < len(TINY.units())  # killed mid-suite

    done = subprocess.run(bench_command(suite_file, out), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert f"{len(kept)} of {len(TINY.units())} runs already finished" in done.stderr
    after = digests(out)
    assert {name: after[name] for name in kept} == kept  # untouched: same mtime and bytes
    assert len(after) == len(TINY.units())
    expected = results_tables((finished / "leaderboard.md").read_text())
    assert results_tables((out / "leaderboard.md").read_text()) == expected


def test_a_corrupt_record_is_reported_by_name_and_redone(tmp_path, suite_file, finished, capsys):
    out = tmp_path / "corrupt"
    shutil.copytree(finished, out)
    victim = store.record_path(out, TINY.runs()[1].run_id)
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    stray = victim.parent / f".{victim.stem}.x1y2.partial"
    stray.write_text('{"format": 1, "run_')
    others = {k: v for k, v in digests(out).items() if k != victim.name}

    argv = ["leaderboard", str(out), "--out", str(tmp_path / "board.md")]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert f"{victim}: is no valid JSON" in err and f"{stray}: is a partial record" in err

    assert cli.main(bench_argv(suite_file, out)) == 0
    captured = capsys.readouterr()
    assert f"redoing: {victim}: is no valid JSON" in captured.err
    assert f"redoing: {stray}: is a partial record" in captured.err
    assert f"1 runs done, {len(TINY.units()) - 1} already finished" in captured.out
    assert not stray.exists()
    assert isinstance(store.read_record(victim), dict)
    assert {k: v for k, v in digests(out).items() if k != victim.name} == others
    expected = results_tables((finished / "leaderboard.md").read_text())
    assert results_tables((out / "leaderboard.md").read_text()) == expected


def test_a_record_of_another_configuration_is_redone(tmp_path, finished, capsys):
    out = tmp_path / "stale"
    shutil.copytree(finished, out)
    path = store.record_path(out, TINY.runs()[0].run_id)
    record = json.loads(path.read_text())
    record["config"]["budget"]["eval_episodes"] = 7
    path.write_text(json.dumps(record))
    _, todo, problems = plan(TINY, out)
    assert [c.run_id for c in todo] == [TINY.runs()[0].run_id]
    assert [str(p) for p in problems] == [f"{path}: was run with another configuration"]
    # A field added since, absent from an older record, reads as its default: same run.
    record["config"]["budget"]["eval_episodes"] = TINY.budget.eval_episodes
    del record["config"]["agent"]["trained_on"]
    path.write_text(json.dumps(record))
    assert plan(TINY, out)[1:] == ([], [])


def test_a_direct_fem_learner_is_named_apart_and_needs_a_budget():
    fem = AgentSpec("sb3-ppo", timesteps=4000, trained_on="fem")
    assert (fem.label, fem.slug) == ("sb3-ppo (FEM, 4000 steps)", "sb3-ppo-fem-t4000")
    assert AgentSpec("sb3-ppo", timesteps=4000).slug == "sb3-ppo-t4000"
    with pytest.raises(ValueError, match="needs a timesteps budget"):
        AgentSpec("sb3-ppo", trained_on="fem")
    with pytest.raises(ValueError, match="trained_on must be 'proxy' or 'fem'"):
        AgentSpec("sb3-ppo", timesteps=10, trained_on="mujoco")


#: The peers alone, at their coarsest: the 189-node cantilever, 7-segment proxies, no rod.
PEERS = Suite(
    name="peers-only",
    grids=(),
    budget=Budget(peers_grids=((21, 3, 3),), peers_segments=(7,), peers_rod_elements=()),
    measurements=("peers",),
)


def test_the_peers_measurement_sets_the_fem_beside_mujocos_flex_and_beam_theory(tmp_path):
    path = tmp_path / "peers.json"
    path.write_text(json.dumps(PEERS.as_dict()))
    out = tmp_path / "out"
    assert cli.main(bench_argv(path, out)) == 0
    tables = read(store.record_path(out, "peers"))["metrics"]["peers"]
    cantilever, arc = tables["cantilever"], tables["arc"]
    # The reference: 0.3 × 0.03 × 0.03 m, E = 1e7 Pa, ν = 0.3, ρ = 1000 kg/m³ under its
    # weight. Timoshenko's shear term over Euler–Bernoulli's sag is 4EI/(κGAL²) =
    # 2(1 + ν)/(3κ)·(a/L)², κ = 5/6: 1.04 %.
    q, inertia = 1000 * 9.81 * 0.03**2, 0.03**4 / 12
    euler_bernoulli = q * 0.3**4 / (8 * 1e7 * inertia)
    reference = cantilever["timoshenko"]
    assert reference / euler_bernoulli == pytest.approx(1 + 2 * 1.3 / 2.5 * 0.1**2, rel=1e-12)
    rows = {r["model"]: r for r in cantilever["rows"]}
    assert set(rows) == {"FEM P1", "FEM P2", "flex full", "flex quadratic"}
    assert all(r["nodes"] == 189 and r["dofs"] == 540 for r in rows.values())  # matched
    assert all(r["rate"] > 0 for r in rows.values())
    # On 2 × 2 cells across, linear tets lock (the FEM's and the flex's alike: ≥ 30 % too
    # stiff); quadratic elements on the same nodes are within 5 % of beam theory.
    for model in ("FEM P1", "flex full"):
        assert rows[model]["sag"] < 0.7 * reference
    for model in ("FEM P2", "flex quadratic"):
        assert rows[model]["sag"] == pytest.approx(reference, rel=0.05)
    # The flex has no static solver: its quasi-static steps land where it settles dynamically.
    for model in ("flex full", "flex quadratic"):
        settled, _ = rows[model]["dynamic"]
        assert settled == pytest.approx(rows[model]["sag"], rel=1e-3)
    # The proxies' 7-segment arcs: a chord polygon's tip error, second order in the
    # segment length (0.17 % of L at 7 segments, 0.02 % at 20); both backends alike.
    assert arc["rods"] == [] and {r["model"] for r in arc["rows"]} == {
        "MuJoCo proxy",
        "pybullet proxy",
    }
    errors = [r["error"] for r in arc["rows"] if r["dt"] == 0.01]
    assert len(errors) == 2 and max(errors) < 0.0025 * 0.1
    assert abs(errors[0] - errors[1]) < 1e-5
    markdown = (out / "leaderboard.md").read_text()
    assert markdown.startswith("Records: 1 runs and measurements of suite peers-only.")
    assert "## Peers" in markdown and "| FEM P2 | 10×1×1 cells | 189 | 540 |" in markdown
    assert "no PyElastica rows in this run" in markdown


def test_the_leaderboard_command_writes_into_a_folder_and_refuses_an_empty_one(
    tmp_path, finished, capsys
):
    assert cli.main(["leaderboard", str(finished), "--out", str(tmp_path / "board")]) == 0
    printed = capsys.readouterr().out
    assert results_tables(printed) == results_tables((finished / "leaderboard.md").read_text())
    assert (tmp_path / "board" / "leaderboard.md").is_file()
    assert (tmp_path / "board" / "leaderboard.png").is_file()
    assert cli.main(["leaderboard", str(tmp_path / "board")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "holds no finished run records" in err


def test_the_ray_executor_names_its_missing_package(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # find_spec and import both see no ray
    assert cli.main(["bench", "--executor", "ray", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "needs the ray package" in err and "pip install" in err
    assert not (tmp_path / "runs").exists()


def test_the_ray_executor_runs_the_suite_into_the_local_executors_records(finished, on_ray):
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()  # the runner shut down the Ray it started
    assert sorted(digests(on_ray)) == sorted(digests(finished))
    for config in TINY.units():
        local, remote = (read(store.record_path(out, config.run_id)) for out in (finished, on_ray))
        assert comparable(remote) == comparable(local)


def test_a_rerun_on_ray_skips_finished_runs_redoes_a_missing_one_and_reports_failures(
    tmp_path, on_ray, capsys
):
    out = tmp_path / "resumed"
    shutil.copytree(on_ray, out)
    missing = store.record_path(out, TINY.runs()[2].run_id)
    expected = comparable(read(missing))
    missing.unlink()
    kept = digests(out)
    grid = dataclasses.replace(TINY.grids[0], variants=(*TINY.variants, BROKEN))
    suite = dataclasses.replace(TINY, grids=(grid,), measurements=())
    suite_file = tmp_path / "broken.json"
    suite_file.write_text(json.dumps(suite.as_dict()))

    ids = {config.run_id for config in suite.units()}
    ran = sum(Path(name).stem in ids for name in kept)  # not the measurements' records

    assert cli.main([*bench_argv(suite_file, out), "--executor", "ray", "--workers", "1"]) == 1
    captured = capsys.readouterr()
    assert f"{ran} of {len(suite.units())} runs already finished" in captured.err
    assert f"1 runs done, {ran} already finished, 2 failed" in captured.out
    for config in suite.runs():
        if config.variant == BROKEN:
            assert f"run {config.run_id} failed: BackendNotFound: unknown proxy" in captured.err
            assert not store.record_path(out, config.run_id).exists()
    after = digests(out)
    assert {name: after[name] for name in kept} == kept  # untouched: same mtime and bytes
    assert comparable(read(missing)) == expected


def test_the_ray_executor_joins_the_given_address_or_says_why_not(
    tmp_path, suite_file, monkeypatch, capsys
):
    ray = pytest.importorskip("ray")
    asked = {}

    def unreachable(address=None, **options):
        asked.update(options, address=address)
        raise ConnectionError("no cluster there")

    monkeypatch.setattr(ray, "init", unreachable)
    argv = [*bench_argv(suite_file, tmp_path), "--executor", "ray", "--address", "ray://head:1"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot join ray://head:1: no cluster there" in err
    assert asked["address"] == "ray://head:1" and asked["num_cpus"] is None
    assert cli.main([*bench_argv(suite_file, tmp_path), "--address", "ray://head:1"]) == 2
    assert "give it with --executor ray" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_suites_are_data_that_round_trip_and_name_their_runs_uniquely(tmp_path, capsys):
    for suite in (*SUITES.values(), TINY):
        assert Suite.from_dict(json.loads(json.dumps(suite.as_dict()))) == suite
        ids = [run.run_id for run in suite.runs()]
        assert len(set(ids)) == len(ids)
    smoke = SUITES["smoke"]
    assert smoke.robots == ("Trunk",) and len(smoke.variants) == 2
    assert smoke.budget.eval_episodes == 2 and smoke.budget.transfer_episodes == 1
    variants = {v.name: v for v in SUITES["paper"].variants}
    assert variants["nominal-mujoco"].env_kwargs() == {"backend": "mujoco", "params": "nominal"}
    assert variants["noise10%-s1"].env_kwargs() == {
        "backend": "mujoco",
        "param_noise": 0.1,
        "noise_seed": 1,
    }
    assert {"noise0.1%-s0", "noise1%-s1", "noise5%-s0"} <= set(variants)
    flat = {"name": "flat", "robots": ["Trunk"], "variants": [{"name": "calibrated-mujoco"}]}
    flat["agents"] = [{"name": "random"}]
    assert [run.run_id for run in Suite.from_dict(flat).runs()] == [
        "Trunk-calibrated-mujoco-random-s0"
    ]
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x"}')
    assert cli.main(["bench", "--suite", str(bad), "--out", str(tmp_path)]) == 2
    assert "is no suite file" in capsys.readouterr().err
    snake = dataclasses.replace(
        TINY, grids=(dataclasses.replace(TINY.grids[0], robots=("Snake",)),)
    )
    bad.write_text(json.dumps(snake.as_dict()))
    assert cli.main(["bench", "--suite", str(bad), "--out", str(tmp_path)]) == 2
    assert "unknown robot 'Snake'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_direct_fem_learner_trains_and_plays_on_the_fem(tmp_path, monkeypatch):
    from softproxy_bench import registry
    from softproxy_bench.bench import run as bench_run
    from softproxy_bench.bench.suite import RunConfig

    trained = {}

    class StillLearner:
        """Trains nowhere (records where it was asked to) and holds every action at 0."""

        @staticmethod
        def train(env_id, **kwargs):
            trained.update(env_id=env_id, **kwargs)
            return tmp_path / "policy.npz"

        @staticmethod
        def policy(env, seed=0, path=None):
            return lambda obs: np.zeros(env.action_space.shape, np.float32)

    installed = registry.load_agent
    monkeypatch.setattr(
        registry, "load_agent", lambda name: StillLearner if name == "still" else installed(name)
    )
    agent = AgentSpec("still", timesteps=10, trained_on="fem")
    budget = Budget(eval_episodes=1, transfer_episodes=1, transfer_steps=1)
    record = bench_run.execute(
        RunConfig("t", "Trunk", CALIBRATED_MUJOCO, agent, 0, budget), tmp_path
    )
    assert trained["env_id"] == "Trunk-FEM-v0" and trained["backend"] is None
    assert trained["env_kwargs"] == {"command": "configuration", "dt": budget.dt}
    assert trained["eval_episodes"] == budget.transfer_episodes
    fem = record["metrics"]["fem"]  # played on the FEM env itself: no QP, no tracking
    assert fem["episodes"] == 1 and fem["qp_statuses"] == {}
    assert math.isnan(fem["tracking_error"]) and "tracking_error" not in record["series"][0]["fem"]
