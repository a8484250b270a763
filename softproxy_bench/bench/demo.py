"""The demo: a shipped policy on its calibrated proxy, then carried out on the FEM.

One episode of the robot's shipped policy on its calibrated proxy (``{Robot}-Proxy-v0``,
MuJoCo), then the same policy from the same start through the closed-loop transfer
(``{Robot}-Transfer-v0``: the FEM tracks the proxy through the inverse QP). Both are
recorded into one Rerun file, the proxy under ``proxy/`` and the FEM under ``fem/`` at
every physics step on one ``sim_time`` timeline, with their outcomes and the tracking
error as scalars. The proxy's wall time is that of an unrecorded episode; the FEM's
includes its recording, small beside the FEM's own steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
from tqdm import tqdm

from softproxy_bench import registry
from softproxy_bench.bench.episodes import (
    load_policy,
    run_episode,
    shipped_agent,
    summary,
    task_name,
    transfer_id,
)
from softproxy_bench.viz import RecordEpisode, Recorder, step_scalars

__all__ = ["DEFAULT_STEPS", "DEMO_SEED", "DemoResult", "demo_table", "run_demo"]

#: The start of the demo's episodes: the first of the leaderboards' held-out goals.
DEMO_SEED = 10_000
#: Env steps of a robot's demo where its full episode takes more than a few minutes: the
#: Multigait's 12 steps took 5.5 min on the FEM (2 cores shared with other jobs); 7 are
#: one cycle of its gait (``WalkForward.gait``), about 3 min.
DEFAULT_STEPS = {"Multigait": 7}


@dataclass(frozen=True)
class DemoResult:
    """The two episodes' :func:`~softproxy_bench.bench.episodes.summary` figures."""

    robot: str
    agent: str
    steps: int
    full_steps: int
    outcome_key: str
    has_success: bool
    characteristic_length: float
    proxy: dict[str, Any]
    fem: dict[str, Any]
    recording: Path

    @property
    def gap(self) -> float:
        """|FEM − proxy| final outcome over the robot's characteristic length."""
        return abs(self.fem["outcome"] - self.proxy["outcome"]) / self.characteristic_length


def _fem_recorder(recorder: Recorder, bar: tqdm) -> tuple[Callable, ExitStack]:
    """An ``on_step`` that records a transfer env's FEM under ``fem/`` (every physics step
    through :meth:`Recorder.follow`, from the reset on), the goal, and each env step's
    figures as scalars; and the stack that ends the recording."""
    stack = ExitStack()
    following = False

    def on_step(env: gym.Env, info: dict[str, Any]) -> None:
        nonlocal following
        fem = env.unwrapped.fem
        if not following:  # the reset: from here on the FEM is recorded
            following = True
            stack.enter_context(recorder.follow(fem.simulation, "fem"))
            recorder.log(fem.simulation, "fem", fem.task.goal_position())
            return
        reward = sum(v for k, v in info.items() if k.startswith("reward_"))
        recorder.log(fem.simulation, "fem", scalars=step_scalars(info, reward))
        bar.update(1)

    return on_step, stack


def run_demo(
    robot: str = "Trunk",
    out: str | Path = "out/demo",
    steps: int | None = None,
    seed: int = DEMO_SEED,
    progress: bool = True,
) -> DemoResult:
    """Play the demo (module docstring); the recording is ``{out}/{robot}.rrd``.

    Args:
        steps: env steps of each episode, at most the task's episode (success ends one
            sooner); None: the robot's :data:`DEFAULT_STEPS`, else the task's episode.
        seed: the episodes' reset seed (the goal).
    """
    name = task_name(robot)
    task = registry.load_task(name)
    proxy_id = registry.env_id(name, "proxy")
    full = task.max_episode_steps
    steps = min(full, DEFAULT_STEPS.get(robot, full) if steps is None else steps)
    agent = shipped_agent(proxy_id)
    recording = Path(out) / f"{robot.lower()}.rrd"
    recorder = Recorder(recording)
    try:
        env = gym.make(proxy_id, max_episode_steps=steps)
        try:
            policy, _ = load_policy(agent, env, seed)
            proxy = summary(run_episode(env, policy, seed), task)
            # Recorded in a replay: recording every physics step costs more than the
            # proxy's own step, and the replay is the same trajectory (the taps read the
            # state, the policy and the reset are deterministic).
            run_episode(RecordEpisode(env, recorder, "proxy"), policy, seed)
        finally:
            env.close()
        env = gym.make(transfer_id(name), max_episode_steps=steps)
        bar = tqdm(total=steps, desc="FEM transfer", unit="env step", disable=not progress)
        on_step, stack = _fem_recorder(recorder, bar)
        try:
            with stack:
                fem = summary(run_episode(env, policy, seed, on_step), task)
        finally:
            bar.close()
            env.close()
    finally:
        recorder.close()
    return DemoResult(
        robot,
        agent,
        steps,
        full,
        task.outcome_key,
        task.has_success,
        task.characteristic_length,
        proxy,
        fem,
        recording,
    )


def _cell(value: float) -> str:
    """Three significant digits (a proxy's wall time ~0.01 s, its RTF ~300), "–" for NaN."""
    if not math.isfinite(value):
        return "–"
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.3g}"


def demo_table(result: DemoResult) -> str:
    """The markdown table of the demo: per model its success (for a task that has a
    success state), final outcome (mm), sim time, wall time and real-time factor."""
    key = result.outcome_key
    header = ["model", *(["success"] if result.has_success else [])]
    header += [f"final {key} (mm)", "sim time (s)", "wall time (s)", "real-time factor"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, figures in (
        ("proxy (MuJoCo, calibrated)", result.proxy),
        ("FEM (closed-loop transfer)", result.fem),
    ):
        cells = [label, *([str(figures["success"])] if result.has_success else [])]
        outcome = 1000 * figures["outcome"]
        cells += [f"{outcome:.2f}" if math.isfinite(outcome) else "–"]
        cells += [f"{figures['sim_time_s']:.1f}", _cell(figures["wall_s"]), _cell(figures["rtf"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
