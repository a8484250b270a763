"""Benchmark suites as data: robots × proxy variants × agents × seeds, and their budgets.

A :class:`Suite` is one or more :class:`Grid` s under one budget; it expands into
:class:`RunConfig` s, one per (robot, variant, agent, seed) of each grid.
Each run goes through the stages [train] → evaluate on the proxy → transfer to the FEM →
evaluate on the FEM (:mod:`softproxy_bench.bench.run`). Suites round-trip through plain
dicts (JSON), so a record carries the exact configuration it ran and a suite can be given
as a file.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "CALIBRATED_MUJOCO",
    "CALIBRATED_PYBULLET",
    "MEASUREMENTS",
    "NOMINAL_MUJOCO",
    "PAPER_NOISE_LEVELS",
    "ROBOT_MEASUREMENTS",
    "SUITES",
    "SUITE_MEASUREMENTS",
    "AgentSpec",
    "Budget",
    "Grid",
    "MeasureConfig",
    "ProxyVariant",
    "RunConfig",
    "Suite",
    "Unit",
    "degraded",
    "unit_from_dict",
]


@dataclass(frozen=True)
class ProxyVariant:
    """A proxy a policy is trained on, scored on and transferred from.

    Attributes:
        name: the variant's label in tables and run IDs.
        backend: the proxy backend (``mujoco``, ``pybullet``).
        params: None: the task's calibrated record for the backend; ``"nominal"``: the
            design's own values.
        noise: ``param_noise`` level: each parameter × (1 + noise·U(−1, 1)), in [0, 1).
        noise_seed: the seed of that draw (required when ``noise`` > 0).
    """

    name: str
    backend: str = "mujoco"
    params: str | None = None
    noise: float = 0.0
    noise_seed: int | None = None

    def env_kwargs(self) -> dict[str, Any]:
        """The proxy's ``gym.make`` keywords (also the transfer env's, which share them)."""
        kwargs: dict[str, Any] = {"backend": self.backend}
        if self.params is not None:
            kwargs["params"] = self.params
        if self.noise:
            kwargs |= {"param_noise": self.noise, "noise_seed": self.noise_seed}
        return kwargs


CALIBRATED_MUJOCO = ProxyVariant("calibrated-mujoco")
CALIBRATED_PYBULLET = ProxyVariant("calibrated-pybullet", backend="pybullet")
NOMINAL_MUJOCO = ProxyVariant("nominal-mujoco", params="nominal")


def degraded(levels: tuple[float, ...], seeds: tuple[int, ...]) -> tuple[ProxyVariant, ...]:
    """Noise-degraded copies of the calibrated MuJoCo proxy, one per (level, seed)."""
    return tuple(
        ProxyVariant(f"noise{100 * level:g}%-s{seed}", noise=level, noise_seed=seed)
        for level in levels
        for seed in seeds
    )


@dataclass(frozen=True)
class AgentSpec:
    """Who acts: an installed agent (``sb3-ppo``, ``rsl-ppo``, ``scripted``, ``random``).

    Attributes:
        name: the agent's entry-point name.
        timesteps: for a learner, None plays the policy it ships for the robot's proxy;
            a budget (env steps) trains one first.
        trained_on: where a budget is spent: ``"proxy"``, the run's proxy variant (the
            policy then reaches the FEM through the closed-loop transfer), or ``"fem"``,
            the FEM itself with the proxy's action layout (``command="configuration"``;
            the policy then plays on the FEM directly): the direct-FEM baseline.
    """

    name: str
    timesteps: int | None = None
    trained_on: str = "proxy"

    def __post_init__(self) -> None:
        if self.trained_on not in ("proxy", "fem"):
            raise ValueError(f"trained_on must be 'proxy' or 'fem', got {self.trained_on!r}")
        if self.trained_on == "fem" and self.timesteps is None:
            raise ValueError(f"agent {self.name!r} trained_on='fem' needs a timesteps budget")

    @property
    def label(self) -> str:
        """``sb3-ppo (shipped)``, ``sb3-ppo (20000 steps)``, ``sb3-ppo (FEM, 4000 steps)``,
        ``scripted``."""
        if self.timesteps is not None:
            on = "FEM, " if self.trained_on == "fem" else ""
            return f"{self.name} ({on}{self.timesteps} steps)"
        return f"{self.name} (shipped)" if self.name not in _BASELINES else self.name

    @property
    def slug(self) -> str:
        if self.timesteps is not None:
            on = "-fem" if self.trained_on == "fem" else ""
            return f"{self.name}{on}-t{self.timesteps}"
        return f"{self.name}-shipped" if self.name not in _BASELINES else self.name


#: Agents that neither ship nor train a policy.
_BASELINES = frozenset({"scripted", "random"})


@dataclass(frozen=True)
class Budget:
    """How much each stage of a run does.

    Attributes:
        eval_episodes: proxy evaluation episodes, seeds ``eval_seed`` on.
        eval_seed: the first episode seed (10 000 on: the leaderboards' held-out goals),
            the same for every run so that rows compare on the same goals.
        transfer_episodes: FEM transfer episodes, the first of those seeds.
        transfer_steps: env steps of a transfer episode (and of the proxy's own episode
            it is compared with); None: the task's full episode.
        dt: time step of every model, s.
        fem_options: keywords of the FEM backend (a mesh ``resolution``).
        n_envs: parallel envs of a training run.
        speed_steps: env steps of one speed measurement of a proxy (best of
            ``speed_repeats``); ``speed_fem_steps``: of the FEM (one run).
        peers_grids: the peers measurement's cantilever node grids (nodes per axis);
            ``peers_segments``: its proxies' segment counts on the arc;
            ``peers_rod_elements``: its PyElastica rods' element counts (empty: no rod,
            and no PyElastica needed). None: :mod:`~softproxy_bench.bench.peers`'s own.
    """

    eval_episodes: int = 10
    eval_seed: int = 10_000
    transfer_episodes: int = 1
    transfer_steps: int | None = None
    dt: float = 0.01
    fem_options: dict[str, Any] = field(default_factory=dict)
    n_envs: int = 1
    speed_steps: int = 50
    speed_repeats: int = 3
    speed_fem_steps: int = 7
    peers_grids: tuple[tuple[int, int, int], ...] | None = None
    peers_segments: tuple[int, ...] | None = None
    peers_rod_elements: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        # JSON gives lists; a record's budget must compare equal to the suite's.
        if self.peers_grids is not None:
            object.__setattr__(self, "peers_grids", tuple(tuple(g) for g in self.peers_grids))
        for name in ("peers_segments", "peers_rod_elements"):
            if (value := getattr(self, name)) is not None:
                object.__setattr__(self, name, tuple(value))


@dataclass(frozen=True)
class RunConfig:
    """One run of a suite: a robot, a proxy variant, an agent and a seed (training and
    the policy's own randomness), under the suite's budget."""

    suite: str
    robot: str
    variant: ProxyVariant
    agent: AgentSpec
    seed: int
    budget: Budget

    @property
    def run_id(self) -> str:
        """A file-safe unique name, e.g. ``Trunk-calibrated-mujoco-sb3-ppo-shipped-s0``."""
        raw = f"{self.robot}-{self.variant.name}-{self.agent.slug}-s{self.seed}"
        return re.sub(r"[^A-Za-z0-9._-]+", "_", raw)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        return cls(
            suite=data["suite"],
            robot=data["robot"],
            variant=ProxyVariant(**data["variant"]),
            agent=AgentSpec(**data["agent"]),
            seed=data["seed"],
            budget=Budget(**data["budget"]),
        )


#: What a suite can measure once per robot (:mod:`softproxy_bench.bench.measure`).
ROBOT_MEASUREMENTS = ("speed", "calibration")
#: What a suite measures once, for no robot: ``peers``, other simulators beside this
#: project's models (:mod:`softproxy_bench.bench.peers`).
SUITE_MEASUREMENTS = ("peers",)
MEASUREMENTS = ROBOT_MEASUREMENTS + SUITE_MEASUREMENTS


@dataclass(frozen=True)
class MeasureConfig:
    """One measurement of a suite: for one robot, ``speed`` (its IDs × backends) or
    ``calibration`` (the suite's proxy variants of the robot against the FEM); for the
    suite (``robot`` empty), ``peers``."""

    suite: str
    kind: str
    robot: str
    variants: tuple[ProxyVariant, ...]
    budget: Budget

    def __post_init__(self) -> None:
        if self.kind not in MEASUREMENTS:
            raise ValueError(f"measurement must be one of {MEASUREMENTS}, got {self.kind!r}")
        if (self.kind in SUITE_MEASUREMENTS) != (self.robot == ""):
            raise ValueError(
                f"measurement {self.kind!r} is taken for "
                + ("the suite (robot ''), " if self.kind in SUITE_MEASUREMENTS else "a robot, ")
                + f"got robot {self.robot!r}"
            )

    @property
    def run_id(self) -> str:
        """``Trunk-speed``, ``Multigait-calibration``, ``peers``."""
        return f"{self.robot}-{self.kind}" if self.robot else self.kind

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MeasureConfig:
        return cls(
            suite=data["suite"],
            kind=data["kind"],
            robot=data["robot"],
            variants=tuple(ProxyVariant(**v) for v in data["variants"]),
            budget=Budget(**data["budget"]),
        )


#: What a suite executes: a policy's run or a measurement.
Unit = RunConfig | MeasureConfig


def unit_from_dict(data: dict[str, Any]) -> Unit:
    """A run's or a measurement's configuration from its dict (a record's ``config``)."""
    return MeasureConfig.from_dict(data) if "kind" in data else RunConfig.from_dict(data)


@dataclass(frozen=True)
class Grid:
    """Robots × variants × agents × seeds: each combination is one run."""

    robots: tuple[str, ...]
    variants: tuple[ProxyVariant, ...]
    agents: tuple[AgentSpec, ...]
    seeds: tuple[int, ...] = (0,)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Grid:
        return cls(
            robots=tuple(data["robots"]),
            variants=tuple(ProxyVariant(**v) for v in data["variants"]),
            agents=tuple(AgentSpec(**a) for a in data["agents"]),
            seeds=tuple(data.get("seeds", (0,))),
        )


def _union(items: Any) -> tuple:
    """``items`` once each, in their first order."""
    return tuple(dict.fromkeys(items))


@dataclass(frozen=True)
class Suite:
    """Grids of runs under one budget, or a robot's own one in ``robot_budgets`` (a FEM
    episode of the Multigait costs ten of the Trunk's). Several grids let a study pair
    every agent with a few variants and a few agents with many variants, without the
    full product."""

    name: str
    grids: tuple[Grid, ...]
    budget: Budget = field(default_factory=Budget)
    robot_budgets: dict[str, Budget] = field(default_factory=dict)
    measurements: tuple[str, ...] = ()

    @property
    def robots(self) -> tuple[str, ...]:
        return _union(r for grid in self.grids for r in grid.robots)

    @property
    def variants(self) -> tuple[ProxyVariant, ...]:
        return _union(v for grid in self.grids for v in grid.variants)

    @property
    def agents(self) -> tuple[AgentSpec, ...]:
        return _union(a for grid in self.grids for a in grid.agents)

    def runs(self) -> list[RunConfig]:
        """Every run, robots outermost (so that a robot's runs finish together), then the
        grids in order, seeds innermost; run IDs are unique."""
        runs = [
            RunConfig(
                self.name, robot, variant, agent, seed, self.robot_budgets.get(robot, self.budget)
            )
            for robot in self.robots
            for grid in self.grids
            if robot in grid.robots
            for variant in grid.variants
            for agent in grid.agents
            for seed in grid.seeds
        ]
        ids = [run.run_id for run in runs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"suite {self.name!r} names two runs alike: {sorted(ids)}")
        return runs

    def measures(self) -> list[MeasureConfig]:
        """Each of ``measurements`` for each robot, with the robot's variants; then each
        of the suite's own (``peers``) once, under the suite's budget."""
        per_robot = [
            MeasureConfig(
                self.name,
                kind,
                robot,
                _union(v for grid in self.grids if robot in grid.robots for v in grid.variants),
                self.robot_budgets.get(robot, self.budget),
            )
            for robot in self.robots
            for kind in self.measurements
            if kind in ROBOT_MEASUREMENTS
        ]
        once = [
            MeasureConfig(self.name, kind, "", (), self.budget)
            for kind in self.measurements
            if kind in SUITE_MEASUREMENTS
        ]
        return per_robot + once

    def units(self) -> list[Unit]:
        """The runs, then the measurements; IDs are unique."""
        units = [*self.runs(), *self.measures()]
        ids = [unit.run_id for unit in units]
        if len(set(ids)) != len(ids):
            raise ValueError(f"suite {self.name!r} names two units alike: {sorted(ids)}")
        return units

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Suite:
        """A suite from its dict form (a JSON file): ``grids``, or one grid's keys
        (``robots``, ``variants``, ``agents``, ``seeds``) at the top; unknown or missing
        keys raise."""
        grid_keys = {"robots", "variants", "agents", "seeds"}
        if "grids" in data:
            grids = tuple(Grid.from_dict(g) for g in data["grids"])
            rest = {k: v for k, v in data.items() if k != "grids"}
        else:
            grids = (Grid.from_dict(data),)
            rest = {k: v for k, v in data.items() if k not in grid_keys}
        return cls(
            name=rest.pop("name"),
            grids=grids,
            budget=Budget(**rest.pop("budget", {})),
            robot_budgets={k: Budget(**v) for k, v in rest.pop("robot_budgets", {}).items()},
            measurements=tuple(rest.pop("measurements", ())),
            **rest,
        )


#: The noise levels of the paper's degraded proxies: each calibrated parameter ×
#: (1 + level·U(−1, 1)).
PAPER_NOISE_LEVELS = (0.001, 0.01, 0.05, 0.1)

#: About a minute on 2 cores: the Trunk's shipped policy and scripted push on the
#: calibrated MuJoCo proxy and a 10 % noise-degraded copy, scored on two goals, then one
#: transfer episode of 10 env steps (3 s) on the FEM each; the Trunk's speed table (10
#: proxy env steps, 2 FEM ones), its variants' calibration errors, and the peers at their
#: coarsest (the 189-node cantilever, 7-segment proxies, no PyElastica rod).
SMOKE = Suite(
    name="smoke",
    grids=(
        Grid(
            robots=("Trunk",),
            variants=(CALIBRATED_MUJOCO, *degraded((0.1,), (0,))),
            agents=(AgentSpec("sb3-ppo"), AgentSpec("scripted")),
        ),
    ),
    budget=Budget(
        eval_episodes=2,
        transfer_episodes=1,
        transfer_steps=10,
        speed_steps=10,
        speed_repeats=1,
        speed_fem_steps=2,
        peers_grids=((21, 3, 3),),
        peers_segments=(7,),
        peers_rod_elements=(),
    ),
    measurements=MEASUREMENTS,
)

_LEARNED = AgentSpec("sb3-ppo", timesteps=100_000)
#: The direct-FEM baseline: the same recipe (warm start by the scripted push, then PPO)
#: on the FEM itself, at a budget a night affords (a FEM env step costs ~600 proxy ones).
_LEARNED_ON_FEM = AgentSpec("sb3-ppo", timesteps=4_000, trained_on="fem")

#: The paper's comparison, one night on 2 cores with one worker: both robots. Every
#: agent (the shipped policy, the scripted baseline, random actions, and PPO trained on
#: the variant with 100 000 env steps, the Trunk's shipped recipe) on the calibrated
#: proxies of both backends and on the design's own values; PPO trained on each
#: noise-degraded copy of the calibrated MuJoCo proxy (the paper's levels, two noise
#: seeds); and the Trunk's direct-FEM baseline, the same recipe with 4 000 env steps on
#: the FEM. 50 proxy goals; 5 full FEM transfer episodes of the Trunk, 1 of the Multigait
#: (its start is deterministic). 41 runs; each robot's speed table and its variants'
#: calibration errors; and the peers (MuJoCo's flex against the FEM core, PyElastica's
#: rod against the proxies: the ``peers`` extra).
PAPER = Suite(
    name="paper",
    grids=(
        Grid(
            robots=("Trunk", "Multigait"),
            variants=(CALIBRATED_MUJOCO, CALIBRATED_PYBULLET, NOMINAL_MUJOCO),
            agents=(AgentSpec("sb3-ppo"), AgentSpec("scripted"), AgentSpec("random"), _LEARNED),
        ),
        Grid(
            robots=("Trunk", "Multigait"),
            variants=degraded(PAPER_NOISE_LEVELS, (0, 1)),
            agents=(_LEARNED,),
        ),
        Grid(robots=("Trunk",), variants=(CALIBRATED_MUJOCO,), agents=(_LEARNED_ON_FEM,)),
    ),
    budget=Budget(eval_episodes=50, transfer_episodes=5, n_envs=2),
    robot_budgets={"Multigait": Budget(eval_episodes=50, transfer_episodes=1, n_envs=2)},
    measurements=MEASUREMENTS,
)

#: For a cluster (``--executor ray``): the paper's study with both learners, three
#: training seeds, five noise seeds per level, the Trunk's direct-FEM baseline with
#: 20 000 FEM env steps, 20 FEM transfer episodes of the Trunk and 3 of the Multigait.
#: 291 runs.
FULL = Suite(
    name="full",
    grids=(
        Grid(
            robots=("Trunk", "Multigait"),
            variants=(CALIBRATED_MUJOCO, CALIBRATED_PYBULLET, NOMINAL_MUJOCO),
            agents=(AgentSpec("scripted"), AgentSpec("random")),
        ),
        Grid(
            robots=("Trunk", "Multigait"),
            variants=(
                CALIBRATED_MUJOCO,
                CALIBRATED_PYBULLET,
                NOMINAL_MUJOCO,
                *degraded(PAPER_NOISE_LEVELS, (0, 1, 2, 3, 4)),
            ),
            agents=(_LEARNED, AgentSpec("rsl-ppo", timesteps=100_000)),
            seeds=(0, 1, 2),
        ),
        Grid(
            robots=("Trunk",),
            variants=(CALIBRATED_MUJOCO,),
            agents=(AgentSpec("sb3-ppo", timesteps=20_000, trained_on="fem"),),
            seeds=(0, 1, 2),
        ),
    ),
    budget=Budget(eval_episodes=50, transfer_episodes=20, n_envs=2),
    robot_budgets={"Multigait": Budget(eval_episodes=50, transfer_episodes=3, n_envs=2)},
    measurements=MEASUREMENTS,
)

SUITES: dict[str, Suite] = {suite.name: suite for suite in (SMOKE, PAPER, FULL)}
