"""Leaderboard of a results store: markdown tables and a plot of the transfer episodes.

Per robot, tables with one row per run, in the same order: the results (proxy and FEM
success, outcome and return, their gap, the tracking error), which depend on the code and
the seeds alone; a table by goal (each transfer episode's final outcome over the runs,
FEM beside proxy), which tells a policy's shortfall from a goal's; the wall times, which
depend on the machine too; and, for the runs that learned their policy, the frugality
table (what learning cost against what it earned on the FEM). Then the robot's
measurements: the speed table in the paper's layout and the proxy variants' errors
against the FEM. Last, the suite's peers: MuJoCo's flex against the FEM core,
PyElastica's rod against the proxies. The plot has a panel per robot: the outcome (the
Trunk's cube–goal distance, the Multigait's forward distance) over the first transfer
episode of each run that learned its policy (of every run where none did), the FEM solid
and the proxy's own episode dashed in the same colour.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display is needed or wanted
import matplotlib.pyplot as plt

from softproxy_bench.bench.suite import SUITES, AgentSpec

__all__ = ["markdown", "plot", "write"]


def _order(record: dict[str, Any]) -> tuple:
    config = record["config"]
    return (config["robot"], config["variant"]["name"], _agent(config), config["seed"])


def _agent(config: dict[str, Any]) -> str:
    return AgentSpec(**config["agent"]).label


def _mm(value: float) -> str:
    return "–" if not math.isfinite(value) else f"{1000 * value:.2f}"


def _number(value: float | None) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.2f}"


def _rate(value: float, applies: bool) -> str:
    return f"{100 * value:.0f} %" if applies else "–"


def _robots(records: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    grouped: dict[str, list[dict[str, Any]]] = {}
    for record in sorted(records, key=_order):
        grouped.setdefault(record["config"]["robot"], []).append(record)
    return grouped


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _results(records: list[dict[str, Any]]) -> list[str]:
    metrics = records[0]["metrics"]
    key, success = metrics["outcome_key"], metrics["has_success"]
    header = ["variant", "agent", "seed", "proxy success", f"proxy {key} (mm)"]
    header += ["proxy return", "FEM success", f"FEM {key} (mm)", "FEM return"]
    header += [f"proxy {key}, same goals (mm)", "gap (% of length)", "tracking error (mm)"]
    header += ["FEM diverged"]
    rows = []
    for record in records:
        config, proxy, fem = record["config"], record["metrics"]["proxy"], record["metrics"]["fem"]
        rows.append(
            [
                config["variant"]["name"],
                _agent(config),
                str(config["seed"]),
                _rate(proxy["success_rate"], success),
                _mm(proxy["outcome_mean"]),
                _number(proxy["mean_return"]),
                _rate(fem["success_rate"], success),
                _mm(fem["outcome_mean"]),
                _number(fem.get("mean_return")),
                _mm(fem["proxy_outcome_mean"]),
                f"{100 * fem['gap']:.1f} %",
                _mm(fem["tracking_error"]),
                f"{fem['diverged']} of {fem['episodes']}",
            ]
        )
    return _table(header, rows)


def _by_goal(records: list[dict[str, Any]]) -> list[str]:
    """Per transfer episode (its reset seed: the goal), the final outcome on the FEM and
    on the proxy's own episode over the runs that act by a policy (random actions left
    out): whether the FEM's shortfall is the policy's or the goal's."""
    key = records[0]["metrics"]["outcome_key"]
    finals: dict[int, list[tuple[float, float]]] = {}
    for record in records:
        if record["config"]["agent"]["name"] == "random":
            continue
        for episode in record["series"]:
            fem, proxy = episode["fem"][key], episode["proxy"][key]
            if fem and proxy:
                finals.setdefault(episode["seed"], []).append((fem[-1], proxy[-1]))
    header = ["seed", "runs", f"FEM {key}, median (mm)", f"FEM {key}, range (mm)"]
    header += [f"proxy {key}, median (mm)"]
    rows = []
    for seed, pairs in sorted(finals.items()):
        fem = sorted(f for f, _ in pairs)
        proxy = sorted(p for _, p in pairs)
        rows.append(
            [
                str(seed),
                str(len(pairs)),
                _mm(_median(fem)),
                f"{_mm(fem[0])}–{_mm(fem[-1])}",
                _mm(_median(proxy)),
            ]
        )
    return _table(header, rows)


def _median(values: list[float]) -> float:
    """The median of sorted ``values``."""
    n = len(values)
    return values[n // 2] if n % 2 else (values[n // 2 - 1] + values[n // 2]) / 2


def _walls(records: list[dict[str, Any]]) -> list[str]:
    header = ["variant", "agent", "seed", "train (s)", "proxy evaluation (s)"]
    header += ["FEM transfer (s)", "FEM RTF", "run (s)", "commit"]
    rows = []
    for record in records:
        config, walls, fem = record["config"], record["stage_wall_s"], record["metrics"]["fem"]
        rtf = fem["sim_time_s"] / fem["wall_s"] if fem["wall_s"] > 0 else float("nan")
        rows.append(
            [
                config["variant"]["name"],
                _agent(config),
                str(config["seed"]),
                f"{walls['train']:.0f}" if "train" in walls else "–",
                f"{walls['proxy']:.1f}",
                f"{walls['transfer']:.1f}",
                f"{rtf:.3f}",
                f"{record['wall_time_s']:.1f}",
                record["commit"][:10],
            ]
        )
    return _table(header, rows)


def _learned(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in records if r["config"]["agent"].get("timesteps") is not None]


def _frugality(records: list[dict[str, Any]]) -> list[str]:
    """What learning cost (env steps, wall time) against the FEM result it earned."""
    metrics = records[0]["metrics"]
    key, success = metrics["outcome_key"], metrics["has_success"]
    header = ["variant", "agent", "seed", "env steps", "train (s)", "FEM evaluation (s)"]
    header += ["learning to FEM result (s)", "FEM success", f"FEM {key} (mm)"]
    rows = []
    for record in records:
        config, walls, fem = record["config"], record["stage_wall_s"], record["metrics"]["fem"]
        rows.append(
            [
                config["variant"]["name"],
                _agent(config),
                str(config["seed"]),
                str(config["agent"]["timesteps"]),
                f"{walls['train']:.0f}",
                f"{walls['transfer']:.0f}",
                f"{walls['train'] + walls['transfer']:.0f}",
                _rate(fem["success_rate"], success),
                _mm(fem["outcome_mean"]),
            ]
        )
    return _table(header, rows)


def _count(records: list[dict[str, Any]]) -> str:
    """How many runs of which suite the records are, and whether that is all of it."""
    parts = []
    for name in sorted({r["config"]["suite"] for r in records}):
        n = sum(r["config"]["suite"] == name for r in records)
        if name in SUITES:
            total = len(SUITES[name].units())
            state = "complete" if n >= total else "partial"
            parts.append(f"{n} of the {name} suite's {total} runs and measurements ({state})")
        else:
            parts.append(f"{n} runs and measurements of suite {name}")
    return "Records: " + "; ".join(parts) + "."


def _budget(records: list[dict[str, Any]]) -> str:
    budget = records[0]["config"]["budget"]
    steps = budget["transfer_steps"]
    horizon = "full episodes" if steps is None else f"{steps} env steps each"
    return (
        f"Proxy: {budget['eval_episodes']} goals from seed {budget['eval_seed']} (mean "
        f"final outcome). FEM: {budget['transfer_episodes']} closed-loop transfer episode(s) "
        f"on the first of them, {horizon}, beside the proxy's own episodes on the same goals "
        "and horizon; the gap is |FEM − proxy| between those, over the robot's length."
    )


def _is_run(record: dict[str, Any]) -> bool:
    """A policy's run (not a measurement)."""
    return "agent" in record["config"]


def _rtf(value: float | None) -> str:
    return "refused" if value is None else f"{value:.3g}"


def _speed(record: dict[str, Any]) -> list[str]:
    from softproxy_bench.bench.measure import SPEED_DTS

    header = ["model", "backend", *(f"dt = {dt} s" for dt in SPEED_DTS), "env steps", "paper"]
    rows = [
        [
            row["env_id"],
            row["backend"],
            *(_rtf(v) for v in row["rtf"]),
            f"{row['steps']} (best of {row['repeats']})",
            " / ".join(str(v) for v in row["paper"] or ()) or "–",
        ]
        for row in record["metrics"]["speed"]
    ]
    refused = [
        f"- {r['env_id']} on {r['backend']} at dt = {dt} s: {why}"
        for r in record["metrics"]["speed"]
        for dt, why in r["refused"].items()
    ]
    return _table(header, rows) + (["", *refused] if refused else [])


def _calibration(record: dict[str, Any]) -> list[str]:
    header = ["variant", "backend", "calibration trajectory (mm, % of length)"]
    header += ["held-out trajectory (mm, % of length)"]
    rows = []
    for row in record["metrics"]["calibration"]:
        length = row["characteristic_length"]
        cells = [
            f"{_mm(row[k])} ({100 * row[k] / length:.1f} %)"
            for k in ("optimization_error", "validation_error")
        ]
        rows.append([row["variant"], row["backend"], *cells])
    return _table(header, rows)


def _measurements(records: list[dict[str, Any]]) -> list[str]:
    lines: list[str] = []
    for record in sorted(records, key=lambda r: r["config"]["kind"], reverse=True):
        kind = record["config"]["kind"]
        if kind == "speed":
            lines += [
                f"Real-time factor (simulated over wall time; {_machine([record])}, sharing "
                "it with the suite's other work), the paper's layout:",
                "",
                *_speed(record),
                "",
            ]
        else:
            lines += [
                "Proxy error against the FEM: mean surface-point distance over the "
                "snapshots of the calibration trajectory and of the held-out one:",
                "",
                *_calibration(record),
                "",
            ]
    return lines


def _peers(record: dict[str, Any]) -> list[str]:
    from softproxy_bench.bench import peers

    tables = record["metrics"]["peers"]
    return [
        f"Measured side by side in one run ({_machine([record])}, sharing it with the "
        "suite's other work: compare within a table). The settings and sources are "
        "`softproxy_bench.bench.peers`'s docstring.",
        "",
        "### Cantilever: MuJoCo's 3-D flex against the FEM core",
        "",
        *peers.cantilever_lines(tables["cantilever"]),
        "",
        "### Constant-curvature arc: PyElastica's rod against the proxies",
        "",
        *peers.arc_lines(tables["arc"]),
    ]


def markdown(records: list[dict[str, Any]]) -> str:
    """The leaderboard's markdown: how many runs; per robot its results table, its wall
    times, for runs that learned its frugality table, and its measurements (speed,
    calibration errors); then the suite's peers."""
    lines: list[str] = [_count(records), ""]
    runs = _robots([r for r in records if _is_run(r)])
    measured: dict[str, list[dict[str, Any]]] = {}
    for record in records:
        if not _is_run(record):
            measured.setdefault(record["config"]["robot"], []).append(record)
    suite_wide = measured.pop("", [])
    for robot in sorted(set(runs) | set(measured)):
        lines += [f"## {robot}", ""]
        if group := runs.get(robot):
            lines += [_budget(group), "", *_results(group), ""]
            if any(r["series"] for r in group):
                lines += [
                    "By goal: each transfer episode's final outcome over the runs that act "
                    "by a policy (not random actions), on the FEM and in the proxy's own "
                    "episode:",
                    "",
                    *_by_goal(group),
                    "",
                ]
            lines += [f"Wall times ({_machine(group)}):", "", *_walls(group), ""]
            if learned := _learned(group):
                lines += ["Frugality: learning's cost against the FEM result:", ""]
                lines += [*_frugality(learned), ""]
        lines += _measurements(measured.get(robot, []))
    for record in suite_wide:
        lines += ["## Peers", "", *_peers(record), ""]
    return "\n".join(lines)


def _machine(records: list[dict[str, Any]]) -> str:
    # Each row names its own commit: a suite resumed across code changes spans several.
    machine = records[0]["machine"]
    return f"{machine['platform']}, {machine['cpu_count']} CPUs"


def plot(records: list[dict[str, Any]], path: str | Path) -> Path:
    """The PNG of the outcome over each run's first transfer episode (module docstring)."""
    robots = _robots([r for r in records if _is_run(r)])
    fig, axes = plt.subplots(1, len(robots), figsize=(6.5 * len(robots), 4.2), squeeze=False)
    for ax, (robot, group) in zip(axes[0], robots.items(), strict=True):
        key = group[0]["metrics"]["outcome_key"]
        for k, record in enumerate(_learned(group) or group):
            if not record["series"]:
                continue
            episode, colour = record["series"][0], f"C{k % 10}"
            label = f"{record['config']['variant']['name']}, {_agent(record['config'])}"
            for role, style in (("fem", "-"), ("proxy", "--")):
                series = episode[role]
                values = [1000 * v for v in series[key]]
                ax.plot(series["sim_time"], values, style, color=colour, label=f"{label} ({role})")
        ax.set_title(f"{robot}: transfer episode (FEM solid, proxy dashed)")
        ax.set_xlabel("sim time (s)")
        ax.set_ylabel(f"{key} (mm)")
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write(records: list[dict[str, Any]], out: str | Path) -> tuple[Path, Path | None]:
    """Write ``leaderboard.md`` and ``leaderboard.png`` into the folder ``out``, or, for
    ``out`` ending in ``.md``, that file and the PNG of its name beside it; no PNG (None)
    for measurements alone, which have no transfer episode to plot."""
    out = Path(out)
    md = out if out.suffix == ".md" else out / "leaderboard.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(markdown(records) + "\n")
    if not any(_is_run(r) for r in records):
        return md, None
    return md, plot(records, md.with_suffix(".png"))
