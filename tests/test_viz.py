"""Rerun recordings read back with rerun's own loader."""

from __future__ import annotations

import numpy as np
from rerun.chunk import RrdReader

from softproxy_bench.cli import main


def test_rollout_writes_readable_recording(tmp_path, capsys):
    path = tmp_path / "trunk.rrd"
    steps = 5
    assert main(["rollout", "Trunk-Proxy-v0", "--steps", str(steps), "--rrd", str(path)]) == 0
    out = capsys.readouterr().out
    assert "return" in out and "RTF" in out and "success" in out
    rows: dict[str, int] = {}
    times: dict[str, set[float]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if "sim_time" in chunk.timeline_names:
            column = chunk.to_record_batch().column("sim_time").to_pylist()
            seconds = [t.total_seconds() for t in column]  # durations come back as timedelta
            times.setdefault(chunk.entity_path, set()).update(seconds)
    for entity in ("surface", "skeleton", "cube", "goal"):
        assert rows[f"/proxy/{entity}"] == steps + 1, entity  # reset + every step
    for term in ("reward", "reward_distance", "reward_contact"):
        assert rows[f"/proxy/scalars/{term}"] == steps
    # sim_time advances by one env step (0.3 s) per frame.
    surface_times = np.array(sorted(times["/proxy/surface"]))
    assert len(surface_times) == steps + 1
    np.testing.assert_allclose(np.diff(surface_times), 0.3, atol=1e-6)
