"""The core names no plugin: backends, tasks and agents reach it through the registry only.

The one exception is the benchmark's peer stage, which measures particular engines (the FEM
core against MuJoCo's flex and the proxies on cantilevers) and so must build them itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

import softproxy_bench

CORE = Path(softproxy_bench.__file__).parent
PLUGINS = ("softproxy_bench.backends", "softproxy_bench.tasks", "softproxy_bench.agents")
# The peer stage's modules, relative to the core.
MEASURES_ENGINES = {Path("bench/peers.py"), Path("bench/cantilever.py")}


def plugin_imports(path: Path) -> list[str]:
    """The modules under ``PLUGINS`` that the file imports, at any depth of its code."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        else:
            continue
        found += [n for n in names if n.startswith(PLUGINS)]
    return found


def core_modules() -> list[Path]:
    """The core's own modules: the plugin folders are linked into the package tree in an
    editable checkout, and are not the core."""
    skip = {name.rsplit(".", 1)[1] for name in PLUGINS}
    return [
        path for path in sorted(CORE.rglob("*.py")) if path.relative_to(CORE).parts[0] not in skip
    ]


def test_the_core_imports_no_backend_task_or_agent_by_name():
    offenders = {
        str(path.relative_to(CORE)): imports
        for path in core_modules()
        if path.relative_to(CORE) not in MEASURES_ENGINES and (imports := plugin_imports(path))
    }
    assert not offenders, offenders


def test_the_scan_sees_a_plugin_import(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from softproxy_bench.backends.mujoco import MujocoProxy\n")
    assert plugin_imports(module) == ["softproxy_bench.backends.mujoco"]
    assert len(core_modules()) > 20 and Path("bench/peers.py") in {
        p.relative_to(CORE) for p in core_modules()
    }
