"""Every ```python block of the README runs on its own.

Each block runs in a fresh interpreter, not only a fresh namespace: this test session has
already imported ``softproxy_bench`` (which registers the IDs with Gymnasium), so a block
that forgot ``import softproxy_bench`` would pass an in-process ``exec``. All blocks are
cheap (a few seconds each: no block steps a FEM), so none is skipped.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
# Runs the block given on stdin in a fresh namespace; tracebacks name README.md:LINE.
RUNNER = (
    "import sys; source, name = sys.stdin.read(), sys.argv[1]; "
    "exec(compile(source, name, 'exec'), {'__name__': '__main__'})"
)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(line of the block's first code line, code) for every ```python block of ``text``."""
    return [(text.count("\n", 0, m.start(1)) + 1, m.group(1)) for m in FENCE.finditer(text)]


BLOCKS = python_blocks(README.read_text())


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 3  # the regex still finds them


@pytest.mark.parametrize(("line", "code"), BLOCKS, ids=[f"line{line}" for line, _ in BLOCKS])
def test_block_runs_on_its_own(line: int, code: str):
    # Line numbers of the traceback match the README's: the code is padded to its line.
    padded = "\n" * (line - 1) + code
    run = subprocess.run(
        [sys.executable, "-c", RUNNER, str(README)],
        input=padded,
        capture_output=True,
        text=True,
        timeout=120,
    )
    first = code.splitlines()[0]
    assert run.returncode == 0, f"README.md:{line} block {first!r} raised:\n{run.stderr[-3000:]}"
