"""Shared fixtures: every test over environments is parametrized from the registry."""

from __future__ import annotations

import pytest

from softproxy_bench import registry


def env_cases() -> list[tuple[str, str]]:
    """(ID, backend) for every registered ID and every installed backend of its fidelity."""
    return [
        (id_, backend)
        for id_, (task, fidelity) in registry.env_ids().items()
        for backend in registry.backend_names(fidelity, registry.task_design(task))
    ]


# The contract tests do not depend on resolution: FEM envs run on a coarse mesh at the
# largest dt they take so the registry-wide suite stays fast (by ID, else by fidelity).
FAST_KWARGS = {
    "fem": {"dt": 0.03, "backend_options": {"resolution": 1}},
    # 0.75 (2 680 nodes): at 0.5 one element spans a chamber's height. The pneumatic FEM
    # takes dt up to 0.03 s, but beyond 0.02 s its step iterates Newton's method and is
    # slower per simulated second (RTF 0.063 against 0.18 at resolution 1).
    "Multigait-FEM-v0": {"dt": 0.02, "backend_options": {"resolution": 0.75}},
}


def fast_kwargs(env_id: str) -> dict:
    """Keywords that make ``env_id`` cheap to step in tests."""
    fidelity = registry.env_ids()[env_id][1]
    return dict(FAST_KWARGS.get(env_id, FAST_KWARGS.get(fidelity, {})))


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if {"env_id", "backend"} <= set(metafunc.fixturenames):
        cases = env_cases()
        metafunc.parametrize(("env_id", "backend"), cases, ids=[f"{i}-{b}" for i, b in cases])
