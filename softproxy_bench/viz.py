"""Rerun recordings of any Simulation: surface mesh, skeleton, objects, goal, rewards.

Entities are logged under a prefix (``proxy/``, ``fem/``) so two simulations of the same
robot can be recorded side by side in one file. Time is the ``sim_time`` timeline (s).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from softproxy_bench.simulation import Simulation

__all__ = ["Recorder"]


class Recorder:
    """Writes a Rerun recording (``.rrd``) to a file; no viewer needed.

    Args:
        path: output file.
        application_id: Rerun application id shown in the viewer.
    """

    def __init__(self, path: str | Path, application_id: str = "softproxy_bench") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = rr.RecordingStream(application_id)
        self.stream.save(self.path)
        self._static_logged: set[str] = set()

    def log(
        self,
        sim: Simulation,
        prefix: str = "proxy",
        goal: np.ndarray | None = None,
        scalars: dict[str, float] | None = None,
        time: float | None = None,
    ) -> None:
        """Log the simulation's current state at ``time`` (default: its sim time, s).

        Args:
            goal: a goal point (3,) m, drawn as a point.
            scalars: named values (reward terms, tracking error, actuation, …) plotted over
                time under ``{prefix}/scalars``.
        """
        rec = self.stream
        rec.set_time("sim_time", duration=sim.time if time is None else time)
        rec.log(
            f"{prefix}/surface",
            rr.Mesh3D(
                vertex_positions=sim.surface_vertices(),
                triangle_indices=sim.design.surface.faces,
            ),
        )
        points = sim.skeleton_points()
        rec.log(f"{prefix}/skeleton", rr.LineStrips3D([points]), rr.Points3D(points, radii=0.002))
        for obj in sim.scene.objects:
            pose = sim.object_pose(obj.name)
            w, x, y, z = pose[3:]
            rec.log(
                f"{prefix}/{obj.name}",
                rr.Boxes3D(
                    centers=[pose[:3]],
                    half_sizes=[np.asarray(obj.size) / 2],
                    quaternions=[rr.Quaternion(xyzw=[x, y, z, w])],
                ),
            )
        if goal is not None:
            rec.log(f"{prefix}/goal", rr.Points3D([goal], radii=0.004, colors=[(0, 200, 0)]))
        for name, value in (scalars or {}).items():
            rec.log(f"{prefix}/scalars/{name}", rr.Scalars(value))

    def close(self) -> None:
        """Flush and close the file."""
        self.stream.flush()
        self.stream.disconnect()
