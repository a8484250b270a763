"""``softproxy demo``: the shipped policy on its proxy and through the transfer to the FEM,
its table and its Rerun recording of both (read back with rerun's own loader); one env
step of each robot."""

from __future__ import annotations

import numpy as np
from rrd_files import chunks, times

from softproxy_bench import cli


def table_rows(out: str) -> list[list[str]]:
    """The printed markdown table's rows, header first (the separator left out)."""
    lines = [line for line in out.splitlines() if line.startswith("| ")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines]


def test_the_trunk_demo_prints_both_models_and_records_them_side_by_side(tmp_path, capsys):
    assert cli.main(["demo", "--steps", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    header, proxy, fem = table_rows(out)
    assert header == [
        "model",
        "success",
        "final distance (mm)",
        "sim time (s)",
        "wall time (s)",
        "real-time factor",
    ]
    assert proxy[0].startswith("proxy") and fem[0].startswith("FEM")
    for row in (proxy, fem):
        assert row[1] in ("True", "False")
        assert float(row[3]) == 0.3  # one env step of the Trunk
        assert float(row[4]) > 0 and float(row[5]) > 0
    assert "1 env steps (of the full episode's 20: --steps 20 plays it all)" in out
    path = tmp_path / "trunk.rrd"
    assert f"open it    rerun {path}" in out

    found = chunks(path)
    for prefix in ("proxy", "fem"):  # every physics step of dt 0.01 s, from the reset on
        at = times(found[f"/{prefix}/surface"], "Mesh3D:vertex_positions")
        np.testing.assert_allclose(at, np.arange(31) * 0.01, atol=1e-9)
        assert f"/{prefix}/goal" in found and f"/{prefix}/cube" in found
    assert "/fem/scalars/tracking_error" in found and "/fem/scalars/proxy_distance" in found


def test_the_multigait_demo_has_no_success_column(tmp_path, capsys):
    argv = ["demo", "--robot", "Multigait", "--steps", "1", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    header, proxy, fem = table_rows(capsys.readouterr().out)
    assert header[:2] == ["model", "final forward_distance (mm)"]
    assert float(proxy[2]) == float(fem[2]) == 0.6  # one env step of the Multigait
    found = chunks(tmp_path / "multigait.rrd")
    assert "/proxy/surface" in found and "/fem/surface" in found


def test_an_unknown_robot_is_refused_in_one_line(tmp_path, capsys):
    assert cli.main(["demo", "--robot", "Snake", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown robot 'Snake'" in err
    assert not list(tmp_path.iterdir())
