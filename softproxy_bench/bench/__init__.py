"""The benchmark runner and the demo.

- :mod:`~softproxy_bench.bench.suite`: suites as data (robots × proxy variants × agents ×
  seeds, a budget), ``SUITES["smoke"]`` and ``SUITES["paper"]``;
- :mod:`~softproxy_bench.bench.run`: one run's stages, into its record;
- :mod:`~softproxy_bench.bench.store`: the records, one JSON file per finished run;
- :mod:`~softproxy_bench.bench.executor`: the local process-pool and the Ray executors,
  with progress;
- :mod:`~softproxy_bench.bench.leaderboard`: markdown tables and a plot of a store;
- :mod:`~softproxy_bench.bench.demo`: ``softproxy demo``.
"""

from softproxy_bench.bench.executor import BenchResult, ExecutorUnavailable, run_suite
from softproxy_bench.bench.suite import (
    SUITES,
    AgentSpec,
    Budget,
    ProxyVariant,
    RunConfig,
    Suite,
    degraded,
)

__all__ = [
    "SUITES",
    "AgentSpec",
    "BenchResult",
    "Budget",
    "ExecutorUnavailable",
    "ProxyVariant",
    "RunConfig",
    "Suite",
    "degraded",
    "run_suite",
]
