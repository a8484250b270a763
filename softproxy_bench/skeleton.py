"""Rest geometry of a beam skeleton, state points along it, and surface skinning.

Engine-independent: every proxy backend discretizes the beams into the same frames, so the
same state points and the same surface-mesh skinning apply to all of them.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from softproxy_bench.design import RobotDesign
from softproxy_bench.ramp import CommandRamp

__all__ = ["Skeleton", "SkinnedProxy", "Skinning", "hinge_order", "orthonormal_frame"]


def orthonormal_frame(axis) -> np.ndarray:
    """(3, 3) rotation with column 0 along ``axis`` and column 2 as close to world +z as
    possible (for a nearly vertical axis: column 1 as close to +y).

    A beam along +x gets the identity; a horizontal beam's local z is world up, so a flat
    section's height is vertical whatever way the beam points.
    """
    x = np.asarray(axis, dtype=float)
    x = x / np.linalg.norm(x)
    if abs(x[2]) < 0.9:
        z = np.array([0.0, 0.0, 1.0]) - x[2] * x
        z /= np.linalg.norm(z)
        return np.column_stack([x, np.cross(z, x), z])
    y = np.array([0.0, 1.0, 0.0]) - x[1] * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def hinge_order(segment: int) -> int:
    """The order of a segment's two bending hinges, as a slice step over (about local z,
    about local y): 1 on even segments, -1 (reversed) on odd ones.

    Finite rotations do not commute: R_z(a)·R_y(b) equals the bend of the two angles
    composed with a twist of a·b/2 about the segment's axis, which a chain accumulates
    segment by segment, turning a diagonal bend out of its plane into a hook (the Trunk
    bent at 12 1/m toward +y and +z at once: its tip 11.7 mm out of the plane).
    Alternating the order cancels the twist of consecutive segments to third order in the
    angles (0.57 mm)."""
    return 1 if segment % 2 == 0 else -1


@dataclass(frozen=True)
class Skeleton:
    """The skeleton's frames at rest.

    Frame 0 of a root beam is its start; each segment adds the frame at its end. A child
    beam that continues its parent's direction starts at the parent's tip (or start)
    frame, shared; a child with its own ``axis`` gets a new start frame there, at the same
    position, oriented along that axis. Each segment is rigid and hangs from its start
    frame.

    Attributes:
        positions: (F, 3) rest frame origins, m.
        rotations: (F, 3, 3) rest frame orientations (column 0 along the beam).
        segments: (S, 2) (start frame, end frame) per segment, in beam order.
        segment_beam: (S,) index of the beam each segment belongs to.
        beam_frames: per beam, the indices of its frames from start to tip.
    """

    positions: np.ndarray
    rotations: np.ndarray
    segments: np.ndarray
    segment_beam: np.ndarray
    beam_frames: tuple[np.ndarray, ...]

    @classmethod
    def from_design(cls, design: RobotDesign) -> Skeleton:
        positions: list[np.ndarray] = []
        rotations: list[np.ndarray] = []
        segments, segment_beam, beam_frames = [], [], []
        ends: dict[str, tuple[int, int]] = {}  # beam name -> (start frame, tip frame)
        for b, beam in enumerate(design.beams):
            if beam.parent is None:
                start = len(positions)
                positions.append(np.asarray(beam.start, dtype=float))
                rotations.append(
                    orthonormal_frame((1.0, 0.0, 0.0) if beam.axis is None else beam.axis)
                )
            else:
                start = ends[beam.parent][0 if beam.from_start else 1]
                if beam.axis is not None and not np.allclose(
                    orthonormal_frame(beam.axis), rotations[start]
                ):
                    positions.append(positions[start])
                    rotations.append(orthonormal_frame(beam.axis))
                    start = len(positions) - 1
            rotation = rotations[start]
            ds = beam.length / beam.n_segments
            frames = [start]
            for _ in range(beam.n_segments):
                positions.append(positions[frames[-1]] + ds * rotation[:, 0])
                rotations.append(rotation)
                segments.append((frames[-1], len(positions) - 1))
                segment_beam.append(b)
                frames.append(len(positions) - 1)
            ends[beam.name] = (frames[0], frames[-1])
            beam_frames.append(np.array(frames))
        return cls(
            positions=np.array(positions),
            rotations=np.array(rotations),
            segments=np.array(segments, dtype=np.int64),
            segment_beam=np.array(segment_beam, dtype=np.int64),
            beam_frames=tuple(beam_frames),
        )

    def points_along(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Interpolation of ``n`` points spread uniformly by rest arc length over all beams.

        Returns:
            (j, k, w): frame index pairs (n,) and weights (n,) so that a point is
            ``(1 - w) * frame_j + w * frame_k``.
        """
        starts = self.positions[self.segments[:, 0]]
        lengths = np.linalg.norm(self.positions[self.segments[:, 1]] - starts, axis=1)
        cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
        s = np.linspace(0.0, cumulative[-1], n)
        seg = np.clip(np.searchsorted(cumulative, s, side="right") - 1, 0, len(lengths) - 1)
        w = (s - cumulative[seg]) / lengths[seg]
        return self.segments[seg, 0], self.segments[seg, 1], np.clip(w, 0.0, 1.0)


@dataclass(frozen=True)
class Skinning:
    """Linear-blend skinning of surface vertices onto skeleton frames.

    Each vertex follows the two end frames of its nearest segment at rest, blended by its
    position along that segment, with a rigid offset in each frame.

    Attributes:
        j, k: (M,) frame indices.
        w: (M,) blend weight of frame k.
        offset_j, offset_k: (M, 3) rest offsets in the frames' local coordinates, m.
    """

    j: np.ndarray
    k: np.ndarray
    w: np.ndarray
    offset_j: np.ndarray
    offset_k: np.ndarray

    @classmethod
    def build(cls, skeleton: Skeleton, vertices: np.ndarray) -> Skinning:
        a = skeleton.positions[skeleton.segments[:, 0]]  # (S, 3)
        b = skeleton.positions[skeleton.segments[:, 1]]
        ab = b - a
        t = np.einsum("msd,sd->ms", vertices[:, None, :] - a[None], ab) / np.einsum(
            "sd,sd->s", ab, ab
        )
        t = np.clip(t, 0.0, 1.0)
        closest = a[None] + t[..., None] * ab[None]
        nearest = np.argmin(np.linalg.norm(vertices[:, None, :] - closest, axis=2), axis=1)
        rows = np.arange(len(vertices))
        j, k = skeleton.segments[nearest, 0], skeleton.segments[nearest, 1]
        rj, rk = skeleton.rotations[j], skeleton.rotations[k]
        return cls(
            j=j,
            k=k,
            w=t[rows, nearest],
            offset_j=np.einsum("mdi,md->mi", rj, vertices - skeleton.positions[j]),
            offset_k=np.einsum("mdi,md->mi", rk, vertices - skeleton.positions[k]),
        )

    def apply(self, positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(M, 3) skinned vertices for frames at ``positions`` (F, 3), ``rotations`` (F, 3, 3)."""
        vj = positions[self.j] + np.einsum("mij,mj->mi", rotations[self.j], self.offset_j)
        vk = positions[self.k] + np.einsum("mij,mj->mi", rotations[self.k], self.offset_k)
        return vj + self.w[:, None] * (vk - vj)


class SkinnedProxy(abc.ABC):
    """What every proxy backend shares: the rate-limited configuration command (its layout:
    :class:`~softproxy_bench.simulation.Simulation`), and state points and skinned surface
    from the skeleton frames.

    A backend calls :meth:`_init_skeleton` once, implements :meth:`_read_frames` (and
    :meth:`_read_state_frames` where the state points' frames alone are cheaper to read), calls
    :meth:`_frames_changed` whenever its state changes (frames and state points are
    computed once per state, however many accessors ask) and takes each step's commands
    from ``self._ramp`` (:class:`~softproxy_bench.ramp.CommandRamp`), from ``_commanded``
    toward ``_target``.
    """

    def _init_skeleton(self, design: RobotDesign) -> None:
        self._ramp = CommandRamp(*design.configuration_limits())
        self._skeleton = Skeleton.from_design(design)
        self._state_j, self._state_k, w = self._skeleton.points_along(design.n_state_points)
        self._state_w, self._state_1mw = w[:, None], (1 - w)[:, None]
        self._skinning = Skinning.build(self._skeleton, design.surface.vertices)
        self._frames_cache: tuple[np.ndarray, np.ndarray] | None = None
        self._points_cache: np.ndarray | None = None

    def _reset_command(self) -> None:
        """Command and target back to rest (:meth:`~softproxy_bench.ramp.CommandRamp.rest`)."""
        self._commanded = self._ramp.rest()
        self._target = self._commanded.copy()

    def actuate(self, command: np.ndarray) -> None:
        """Set the target configuration, clipped to its ranges."""
        self._target = self._ramp.clip(command)

    @abc.abstractmethod
    def _read_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The engine's current frame positions (F, 3) m and rotations (F, 3, 3)."""

    def _read_state_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The current positions (N, 3) m of the two frames j and k that each state point
        interpolates; a backend may read them from the engine without the other frames."""
        positions = self.frames()[0]
        return positions[self._state_j], positions[self._state_k]

    def _frames_changed(self) -> None:
        self._frames_cache = None
        self._points_cache = None

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Current skeleton frames: positions (F, 3) m and rotations (F, 3, 3), read-only."""
        if self._frames_cache is None:
            self._frames_cache = self._read_frames()
            for array in self._frames_cache:
                array.setflags(write=False)
        return self._frames_cache

    def skeleton_points(self) -> np.ndarray:
        """(N, 3) state points along the skeleton, m, read-only (a task asks for them
        several times a step)."""
        if self._points_cache is None:
            frame_j, frame_k = self._read_state_frames()
            points = self._state_1mw * frame_j + self._state_w * frame_k
            points.setflags(write=False)
            self._points_cache = points
        return self._points_cache

    def surface_vertices(self) -> np.ndarray:
        """(M, 3) the shared surface mesh skinned onto the frames, m."""
        return self._skinning.apply(*self.frames())
