"""Offscreen RGB rendering of any Simulation, in pure numpy: no display, no GL context.

A fixed camera looks at the robot from a 3/4 view above the floor. The picture holds the
robot's shared outer surface (``surface_vertices()`` on ``design.surface.faces``), the
scene's boxes (``object_pose``), their shadows cast straight down onto a checkered floor,
and the goal: a disc on the floor, or a diamond where it lies above it. Triangles are
filled into a z-buffer with flat Lambert shading. The renderer reads only the
:class:`~softproxy_bench.simulation.Simulation` protocol, so every backend, proxy or FEM,
is drawn the same way, and it never writes to the simulation.

Image convention: (H, W, 3) uint8, row 0 at the top; the scene's up (the floor's normal,
else −gravity) points up the image, and the robot's long horizontal axis runs left to
right.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from softproxy_bench.design import RigidBox, RobotDesign, Scene
from softproxy_bench.simulation import Simulation

__all__ = ["Camera", "Label", "Renderer", "box_mesh", "frame_camera", "rasterize"]

DEFAULT_WIDTH, DEFAULT_HEIGHT = 320, 240  # px
FOV_Y = np.deg2rad(40.0)  # vertical field of view
AZIMUTH = np.deg2rad(30.0)  # from the robot's side toward its long axis
ELEVATION = np.deg2rad(45.0)  # above the floor: high enough to see past a box beside it
# Margin around the framed content, as a fraction of the robot's rest size: room for it
# to bend and walk without leaving the picture.
PAD = 0.15
AMBIENT, DIFFUSE = 0.35, 0.65
SHADOW = 0.6  # floor brightness in a shadow
# Colours, RGB in [0, 1].
SKY_TOP, SKY_HORIZON = np.array([0.70, 0.80, 0.92]), np.array([0.93, 0.95, 0.97])
FLOOR_LIGHT, FLOOR_DARK = np.array([0.86, 0.86, 0.84]), np.array([0.74, 0.74, 0.72])
ROBOT_COLOUR = np.array([0.92, 0.48, 0.18])
OBJECT_COLOUR = np.array([0.30, 0.50, 0.85])
GOAL_COLOUR = np.array([0.15, 0.75, 0.30])


class Label:
    """What a pixel shows, in :meth:`Renderer.render_labels` (the goal's disc on the floor
    counts as the goal; a shadow as what it falls on)."""

    SKY, FLOOR, GOAL, ROBOT, OBJECT = 0, 1, 2, 3, 4


# A solid's colour by its label (sky and floor are not solids).
PALETTE = np.array([SKY_HORIZON, FLOOR_LIGHT, GOAL_COLOUR, ROBOT_COLOUR, OBJECT_COLOUR])


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: eye (3,) m, orthonormal forward/right/up axes, focal length in px."""

    eye: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    focal: float
    width: int
    height: int

    @classmethod
    def looking(
        cls, eye: np.ndarray, target: np.ndarray, up: np.ndarray, width: int, height: int
    ) -> Camera:
        """A camera at ``eye`` looking at ``target`` (m) with ``up`` up the image."""
        forward = _unit(np.asarray(target) - eye)
        right = _unit(np.cross(forward, up))
        focal = (height / 2) / np.tan(FOV_Y / 2)
        return cls(eye, forward, right, np.cross(right, forward), focal, width, height)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) (x right, y down, px) and depths along forward (N,) m."""
        rel = np.asarray(points, dtype=float) - self.eye
        depth = rel @ self.forward
        with np.errstate(divide="ignore", invalid="ignore"):
            x = self.width / 2 + self.focal * (rel @ self.right) / depth
            y = self.height / 2 - self.focal * (rel @ self.up) / depth
        return np.column_stack([x, y]), depth

    def rays(self) -> np.ndarray:
        """(H·W, 3) ray directions through the pixel centres, row-major, each with a unit
        component along forward (so a ray's parameter is the depth)."""
        u = (np.arange(self.width) + 0.5 - self.width / 2) / self.focal
        v = (self.height / 2 - np.arange(self.height) - 0.5) / self.focal
        uu, vv = np.meshgrid(u, v)
        return self.forward + uu.reshape(-1, 1) * self.right + vv.reshape(-1, 1) * self.up


def _scene_up(scene: Scene) -> np.ndarray:
    """The scene's up: the floor's normal, else against gravity, else +z."""
    if scene.floor is not None:
        return _unit(scene.floor.normal)
    gravity = np.asarray(scene.gravity, dtype=float)
    return -_unit(gravity) if np.any(gravity) else np.array([0.0, 0.0, 1.0])


def _long_axis(points: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The horizontal direction (unit) along which ``points`` spread most; its largest
    component is positive, so the choice does not flip with the SVD's sign."""
    flat = points - np.outer(points @ up, up)
    axis = np.linalg.svd(flat - flat.mean(axis=0), full_matrices=False)[2][0]
    axis = _unit(axis - (axis @ up) * up)
    return axis if axis[np.argmax(np.abs(axis))] > 0 else -axis


def _scene_axes(design: RobotDesign, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit (up, length, side): the scene's up, the robot's long horizontal axis at rest
    (left to right in the picture) and length × up (toward the camera's side)."""
    up = _scene_up(scene)
    length = _long_axis(np.asarray(design.surface.vertices, dtype=float), up)
    return up, length, np.cross(length, up)


def _rest_size(design: RobotDesign) -> float:
    """The diagonal of the robot's rest bounding box, m."""
    rest = np.asarray(design.surface.vertices, dtype=float)
    return float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0)))


def box_mesh(size: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) m and triangles (12, 3) of a box of full ``size`` (3,) m at ``pose``
    (position m, unit quaternion w, x, y, z)."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    w, x, y, z = _unit(pose[3:])
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    vertices = (corners * np.asarray(size) / 2) @ rotation.T + pose[:3]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return vertices, faces


def _diamond_mesh(centre: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """An octahedron of ``radius`` (m) about ``centre`` (3,) m: the goal above the floor."""
    vertices = centre + radius * np.vstack([np.eye(3), -np.eye(3)])
    faces = np.array([(a, b, c) for a in (0, 3) for b in (1, 4) for c in (2, 5)])
    return vertices, faces


def _content_points(design: RobotDesign, scene: Scene) -> np.ndarray:
    """Points the camera must frame (m): the rest surface over its base's travel and the
    objects' initial boxes."""
    rest = np.asarray(design.surface.vertices, dtype=float)
    points = [rest]
    if design.base is not None:
        axis = np.asarray(design.base.axis, dtype=float)
        points += [rest + end * axis for end in design.base.range]
    for obj in scene.objects:
        points.append(box_mesh(obj.size, np.r_[obj.position, 1.0, 0.0, 0.0, 0.0])[0])
    return np.vstack(points)


def frame_camera(design: RobotDesign, scene: Scene, width: int, height: int) -> Camera:
    """The fixed 3/4-view camera that frames the robot's workspace in a ``width`` ×
    ``height`` px image (from the design and scene alone: one camera per environment)."""
    up, length, side = _scene_axes(design, scene)
    points = _content_points(design, scene)
    pad = PAD * _rest_size(design)
    low, high = points.min(axis=0) - pad, points.max(axis=0) + pad
    if scene.floor is not None:  # nothing to frame under the floor
        floor_height = np.asarray(scene.floor.point) @ up
        low, high = _clip_below(low, high, up, floor_height)
    target = (low + high) / 2
    toward_eye = np.cos(ELEVATION) * (np.cos(AZIMUTH) * side + np.sin(AZIMUTH) * length)
    toward_eye = toward_eye + np.sin(ELEVATION) * up
    probe = Camera.looking(target + toward_eye, target, up, width, height)
    corners = np.array(list(itertools.product(*zip(low, high, strict=True))))
    # The nearest eye distance D along the view axis at which every corner lies in the
    # picture: |x| <= tan(half fov) · (D + z) for x along right (up), z along forward.
    rel = corners - target
    half_x, half_y = (width / 2) / probe.focal, (height / 2) / probe.focal
    depth = rel @ probe.forward
    distance = max(
        np.max(np.abs(rel @ probe.right) / half_x - depth),
        np.max(np.abs(rel @ probe.up) / half_y - depth),
    )
    return Camera.looking(target + distance * _unit(toward_eye), target, up, width, height)


def _clip_below(
    low: np.ndarray, high: np.ndarray, up: np.ndarray, floor_height: float
) -> tuple[np.ndarray, np.ndarray]:
    """The box [low, high] with its extent under the floor cut off, where up is an axis."""
    axis = int(np.argmax(np.abs(up)))
    if abs(up[axis]) < 1.0 - 1e-9:  # a tilted floor: keep the box as it is
        return low, high
    low, high = low.copy(), high.copy()
    if up[axis] > 0:
        low[axis] = max(low[axis], floor_height)
    else:
        high[axis] = min(high[axis], -floor_height)
    return low, high


def rasterize(
    pixels: np.ndarray,
    inv_depth: np.ndarray,
    faces: np.ndarray,
    width: int,
    height: int,
    budget: int = 1 << 20,
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The fragments of triangles: pixels whose centre each triangle covers.

    Args:
        pixels: (V, 2) projected vertices, px (x right, y down).
        inv_depth: (V,) 1 / depth of each vertex, 1/m (linear in screen space, so its
            interpolation is perspective-correct).
        faces: (T, 3) vertex indices.
        budget: most fragment candidates held at once: triangles are taken in chunks so
            that one filling the picture (a body next to the eye) costs time, not memory.

    Yields:
        (flat pixel index row·W + column, face index, inverse depth 1/m) arrays, chunk
        by chunk.
    """
    tri = pixels[faces]  # (T, 3, 2)
    ok = np.isfinite(tri).all(axis=(1, 2)) & (inv_depth[faces] > 0).all(axis=1)
    x0 = np.clip(np.ceil(tri[..., 0].min(axis=1) - 0.5), 0, width)
    x1 = np.clip(np.floor(tri[..., 0].max(axis=1) - 0.5), -1, width - 1)
    y0 = np.clip(np.ceil(tri[..., 1].min(axis=1) - 0.5), 0, height)
    y1 = np.clip(np.floor(tri[..., 1].max(axis=1) - 0.5), -1, height - 1)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok &= np.abs(area) > 1e-12
    cols = np.where(ok, np.maximum(x1 - x0 + 1, 0), 0).astype(np.int64)
    rows = np.where(ok, np.maximum(y1 - y0 + 1, 0), 0).astype(np.int64)
    counts = cols * rows
    with np.errstate(divide="ignore", invalid="ignore"):
        edges = _edge_planes(a, b, c, np.where(ok, area, 1.0))
    z = inv_depth[faces]
    for chunk in _chunks(counts, budget):
        idx = np.repeat(chunk, counts[chunk])
        if not len(idx):
            continue
        starts = np.cumsum(counts[chunk]) - counts[chunk]
        local = np.arange(len(idx)) - np.repeat(starts, counts[chunk])
        px = x0[idx].astype(np.int64) + local % cols[idx]
        py = y0[idx].astype(np.int64) + local // cols[idx]
        cx, cy = px + 0.5, py + 0.5
        w = [e[0][idx] + e[1][idx] * cx + e[2][idx] * cy for e in edges]
        inside = (w[0] >= -1e-9) & (w[1] >= -1e-9) & (w[2] >= -1e-9)
        inv = w[0] * z[idx, 0] + w[1] * z[idx, 1] + w[2] * z[idx, 2]
        yield (py * width + px)[inside], idx[inside], inv[inside]


def _edge_planes(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, area: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per triangle, barycentric weight k of vertex k as w = α + β x + γ y (3 × (α, β, γ)):
    the edge function opposite the vertex over twice the signed area."""
    planes = []
    for p, q in ((b, c), (c, a), (a, b)):
        beta, gamma = -(q[:, 1] - p[:, 1]), q[:, 0] - p[:, 0]
        alpha = -(beta * p[:, 0] + gamma * p[:, 1])
        planes.append((alpha / area, beta / area, gamma / area))
    return planes


def _chunks(counts: np.ndarray, budget: int) -> Iterator[np.ndarray]:
    """Consecutive face indices whose counts sum to at most ``budget`` (one at least)."""
    total = np.cumsum(counts)
    start = 0
    while start < len(counts):
        base = total[start - 1] if start else 0
        stop = max(int(np.searchsorted(total, base + budget, side="right")), start + 1)
        yield np.arange(start, stop)
        start = stop


def _shading(
    vertices: np.ndarray, faces: np.ndarray, eye: np.ndarray, light: np.ndarray
) -> np.ndarray:
    """Flat Lambert factor (T,) per triangle, its normal turned toward the eye (the shade
    then needs no consistent winding, which a deformed or flipped mesh may lack)."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, norm, out=np.zeros_like(normal), where=norm > 0)
    facing = np.sign(np.einsum("ij,ij->i", normal, eye - tri.mean(axis=1)))
    lit = np.einsum("ij,j->i", normal * facing[:, None], light)
    return AMBIENT + DIFFUSE * np.clip(lit, 0.0, 1.0)


class Renderer:
    """Draws one robot's scene from a fixed camera; built once per environment.

    Args:
        design: the robot (its rest surface and base travel frame the camera).
        scene: floor, gravity (which way is up) and objects.
        width, height: image size, px.
    """

    def __init__(
        self,
        design: RobotDesign,
        scene: Scene,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
    ) -> None:
        self.design, self.scene = design, scene
        self.width, self.height = width, height
        self.camera = frame_camera(design, scene, width, height)
        self.up, self.length, self.side = _scene_axes(design, scene)
        # Light from above, over the camera's shoulder: the faces it sees are lit.
        self.light = _unit(self.up + 0.5 * self.side + 0.3 * self.length)
        self._background()

    def _background(self) -> None:
        """The static picture: sky gradient and the checkered floor, with depths."""
        cam, n = self.camera, self.width * self.height
        rows = np.repeat(np.linspace(0.0, 1.0, self.height), self.width)[:, None]
        colour = SKY_TOP + (SKY_HORIZON - SKY_TOP) * rows
        inv_depth = np.zeros(n)
        label = np.full(n, Label.SKY, dtype=np.uint8)
        if self.scene.floor is not None:
            rays = cam.rays()
            origin = np.asarray(self.scene.floor.point, dtype=float)
            down = rays @ self.up
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((origin - cam.eye) @ self.up) / down
            hit = (down < 0) & (t > 0)
            points = cam.eye + t[hit, None] * rays[hit]
            colour[hit] = self._floor_colour(points, colour[hit])
            inv_depth[hit] = 1.0 / t[hit]
            label[hit] = Label.FLOOR
        self._colour, self._inv_depth, self._label = colour, inv_depth, label

    def _floor_colour(self, points: np.ndarray, sky: np.ndarray) -> np.ndarray:
        """Checker colours (K, 3) of floor points (K, 3) m, fading into the sky far away
        (where the checker would alias into moiré)."""
        tile = _nice(_rest_size(self.design) / 4)  # m: a scale bar, 1, 2 or 5 × 10^k
        u = np.floor(points @ self.length / tile).astype(np.int64)
        v = np.floor(points @ self.side / tile).astype(np.int64)
        checker = np.where(((u + v) % 2 == 0)[:, None], FLOOR_LIGHT, FLOOR_DARK)
        distance = np.linalg.norm(points - self.camera.eye, axis=1)
        near = self._eye_distance()
        fade = np.clip((distance - 1.2 * near) / (1.5 * near), 0.0, 1.0)[:, None]
        return checker + (sky - checker) * fade

    def _eye_distance(self) -> float:
        """Distance from the eye to where the view axis meets the floor (or 1 m), m."""
        if self.scene.floor is None:
            return 1.0
        down = self.camera.forward @ self.up
        height = (self.camera.eye - np.asarray(self.scene.floor.point)) @ self.up
        return float(height / -down) if down < 0 else 1.0

    def background(self) -> np.ndarray:
        """The empty scene (sky and floor only), (H, W, 3) uint8."""
        return _to_image(self._colour, self.height, self.width)

    def render(self, sim: Simulation, goal: np.ndarray | None = None) -> np.ndarray:
        """The current state of ``sim`` as an (H, W, 3) uint8 image; ``goal`` (3,) m."""
        return self.render_labels(sim, goal)[0]

    def render_labels(
        self, sim: Simulation, goal: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The image (H, W, 3) uint8 and what each pixel shows (H, W) uint8,
        :class:`Label` values."""
        colour, inv_depth = self._colour.copy(), self._inv_depth.copy()
        label = self._label.copy()
        vertices, faces, face_label = self._solids(sim, goal)
        if goal is not None and self.scene.floor is not None:
            self._goal_disc(np.asarray(goal, dtype=float), colour, label)
        self._shadow(vertices, faces, colour, label)
        self._fill(vertices, faces, face_label, colour, inv_depth, label)
        return _to_image(colour, self.height, self.width), label.reshape(self.height, -1)

    def _goal_radius(self) -> float:
        """Goal marker radius, m: a fixed fraction of the framed view."""
        return 0.025 * self._eye_distance()

    def _solids(
        self, sim: Simulation, goal: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every triangle to draw, one mesh: vertices (V, 3) m, faces (T, 3) and their
        labels (T,): the robot, the scene's boxes and an elevated goal."""
        meshes = [(np.asarray(sim.surface_vertices(), dtype=float), sim.design.surface.faces)]
        labels = [Label.ROBOT]
        for obj in sim.scene.objects:
            meshes.append(_object_mesh(obj, sim))
            labels.append(Label.OBJECT)
        if goal is not None and not self._on_floor(np.asarray(goal, dtype=float)):
            meshes.append(_diamond_mesh(np.asarray(goal, dtype=float), self._goal_radius()))
            labels.append(Label.GOAL)
        offsets = np.cumsum([0] + [len(v) for v, _ in meshes])[:-1]
        vertices = np.vstack([v for v, _ in meshes])
        faces = np.vstack([f + o for (_, f), o in zip(meshes, offsets, strict=True)])
        face_label = np.concatenate(
            [np.full(len(f), lab, np.uint8) for (_, f), lab in zip(meshes, labels, strict=True)]
        )
        return vertices, faces, face_label

    def _on_floor(self, point: np.ndarray) -> bool:
        """Whether ``point`` (3,) m lies on the floor, within the goal marker's radius."""
        if self.scene.floor is None:
            return False
        height = (point - np.asarray(self.scene.floor.point)) @ self.up
        return bool(abs(height) < self._goal_radius())

    def _goal_disc(self, goal: np.ndarray, colour: np.ndarray, label: np.ndarray) -> None:
        """Paint the goal's disc on the floor (under a raised goal, a smaller foot)."""
        foot = self._onto_floor(goal[None])[0]
        radius = self._goal_radius() * (1.0 if self._on_floor(goal) else 0.4)
        angle = np.linspace(0.0, 2 * np.pi, 25)[:-1]
        rim = np.outer(np.cos(angle), self.length) + np.outer(np.sin(angle), self.side)
        points = np.vstack([foot, foot + radius * rim])
        fan = np.column_stack([np.zeros(24, int), np.arange(1, 25), np.arange(2, 26) % 24 + 1])
        inside = self._coverage(points, fan) & (label == Label.FLOOR)
        colour[inside] = 0.2 * colour[inside] + 0.8 * GOAL_COLOUR
        label[inside] = Label.GOAL

    def _onto_floor(self, points: np.ndarray) -> np.ndarray:
        """``points`` (N, 3) m moved along up onto the floor plane."""
        origin = np.asarray(self.scene.floor.point, dtype=float)
        return points - np.outer((points - origin) @ self.up, self.up)

    def _coverage(self, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(H·W,) whether each pixel's centre lies in one of the triangles (a mask: a
        pixel covered twice is the same as once)."""
        pixels, depth = self.camera.project(points)
        with np.errstate(divide="ignore"):
            inv = 1.0 / depth
        covered = np.zeros(self.width * self.height, dtype=bool)
        for pixel, _, _ in rasterize(pixels, inv, faces, self.width, self.height):
            covered[pixel] = True
        return covered

    def _shadow(
        self, vertices: np.ndarray, faces: np.ndarray, colour: np.ndarray, label: np.ndarray
    ) -> None:
        """Darken the floor under the solids: their triangles flattened onto it along up
        (light from straight above, so a shadow says where a body is over the floor)."""
        if self.scene.floor is not None:
            shaded = self._coverage(self._onto_floor(vertices), faces) & (label != Label.SKY)
            colour[shaded] *= SHADOW

    def _fill(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        face_label: np.ndarray,
        colour: np.ndarray,
        inv_depth: np.ndarray,
        label: np.ndarray,
    ) -> None:
        """Z-buffer the triangles over the picture, flat-shaded in their label's colour."""
        pixels, depth = self.camera.project(vertices)
        with np.errstate(divide="ignore"):
            inv = 1.0 / depth
        shade = _shading(vertices, faces, self.camera.eye, self.light)
        face_colour = PALETTE[face_label] * shade[:, None]
        for pixel, face, z in rasterize(pixels, inv, faces, self.width, self.height):
            np.maximum.at(inv_depth, pixel, z)
            # The nearest fragment of each pixel won; exact ties resolve to the last
            # written, the same every time.
            won = z == inv_depth[pixel]
            colour[pixel[won]] = face_colour[face[won]]
            label[pixel[won]] = face_label[face[won]]


def _object_mesh(obj: RigidBox, sim: Simulation) -> tuple[np.ndarray, np.ndarray]:
    return box_mesh(np.asarray(obj.size, dtype=float), np.asarray(sim.object_pose(obj.name)))


def _nice(value: float) -> float:
    """The number of the form 1, 2 or 5 × 10^k nearest below ``value`` (> 0)."""
    power = 10.0 ** np.floor(np.log10(value))
    return float(max(m for m in (1.0, 2.0, 5.0) if m * power <= value) * power)


def _to_image(colour: np.ndarray, height: int, width: int) -> np.ndarray:
    """Float RGB in [0, 1], (H·W, 3), as an (H, W, 3) uint8 image."""
    return (np.clip(colour, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).reshape(height, width, 3)
