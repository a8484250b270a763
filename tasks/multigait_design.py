"""The Multigait robot (the paper's robot, SI units; after Shepherd et al., PNAS 2011):
its body, cavities, beam proxy and scene. ``multigait_design`` and ``multigait_scene``
build the RobotDesign and Scene of the WalkForward task (``tasks/multigait.py``).

Geometry. A flat quadruped lying on the floor (z = 0, gravity −z), walking along +x: a
spine of 59 × 30 mm and four legs of 15 mm width splayed ±20° from the x axis, front legs
toward +x; 6.3 mm thick; the footprint is 0.135 × 0.059 m. Each leg bar starts 3 mm inside
the spine's end face so that the joint is solid. A 1 mm bottom layer is the stiff,
nearly inextensible sheet (E = 5 MPa, ν = 0.49); the rest is the soft body (E = 70 kPa,
ν = 0.05). Five cavities (centre, one per leg) sit on the bottom layer under a 2.3 mm
roof, each a row of connected box chambers with 1 mm walls between them (pneu-nets: 10 in
the spine, 8 per leg; the leg's chambers 9 mm wide, leaving 3 mm side walls); inflating
one pushes its chambers' walls apart, lengthens the top over the inextensible bottom and
so bends that limb downward. The walls are ties that keep the roof and the side walls
from ballooning: the volume growth (1.5e-6 m³, twice a leg cavity's own volume) has to
go somewhere, and the shorter each chamber and the thicker its side walls, the more of it
goes into lengthening the top instead of a dome. Measured on the FEM, weightless, in the
body's frame, a leg inflated to 1.5e-6 m³ (default mesh): curvature ≈ −16.5 1/m with
8 chambers of 9 mm, −10.5 (coarser mesh) with 4 of 11 mm and 2 mm walls, which ballooned
into a dome and did not walk (−0.12 mm per gait cycle); a single box balloons more. Open
slits between the chambers (fast pneu-nets) bend less still here (−1 to −6 1/m): without
self-contact between the slit's faces the chambers' walls bulge into the slits instead of
pushing each other. The density is set so that the solid (cavities excluded) weighs
35 g: twice silicone's, because the reference's mass and dimensions are taken as given.

Proxy. The spine is two beams of 29.5 mm from the centre (the first carries the free
joint of the floating robot, the other starts at its start frame); a passive connector
of 9.5 mm runs sideways from each spine end to the root of a 37.6 mm leg. Centre and legs
bend toward −z, one bending DoF each. Sections are the limbs' rectangles with an
effective modulus derived, not copied from the authors' calibration: the composite
out-of-plane E·I of the layered section (transformed-section method: bottom layer plus the
soft body, the cavity's width removed from the soft part where a cavity runs, averaged as
compliance along the beam), divided by the rectangle's w h³/12. The skeleton lies on the
composite neutral axis, 0.72 mm above the floor (inside the bottom layer), and the
capsules' radius is that height, so the proxy rests on the floor as the body does. The
in-plane stiffness that the same effective modulus implies is 3.8× below the composite's:
the legs are never actuated in-plane. Curvature limits are the authors' (21.9 and
41.7 1/m), to be refined by calibration; curvatures and volumes ramp to their targets in
0.3 s.
"""

from __future__ import annotations

import numpy as np

from softproxy_bench.design import (
    Beam,
    BendingDoF,
    Cavity,
    Floor,
    Limb,
    Material,
    RobotDesign,
    Scene,
    SlabBody,
    SurfaceMesh,
)

__all__ = ["extruded_surface", "multigait_design", "multigait_scene"]

MASS = 0.035  # kg
THICKNESS = 0.0063  # m
BOTTOM_THICKNESS = 0.001  # m, the stiff layer
SPINE_HALF, SPINE_WIDTH = 0.0295, 0.030  # m
CONNECTOR = 0.0095  # m, lateral offset of the leg roots from the spine axis
LEG_LENGTH, LEG_WIDTH = 0.0376, 0.015  # m
LEG_ANGLE = np.deg2rad(20.0)
LEG_OVERLAP = 0.003  # m, how far a leg bar reaches into the spine
CAVITY_HEIGHT = (BOTTOM_THICKNESS, 0.004)  # m: on the bottom layer, under a 2.3 mm roof
# Rows of connected chambers (pneu-nets), in the limb's frame, m: the spine's and a leg's.
SPINE_CAVITY = dict(span=(0.006, 0.053), width=0.022, chambers=10, wall=0.001)
LEG_CAVITY = dict(span=(0.006, 0.037), width=0.009, chambers=8, wall=0.001)
VOLUME_MAX = {"centre": 2.0e-6, "leg": 1.5e-6}  # m³
CURVATURE_MAX = {"centre": 21.9, "leg": 41.7}  # 1/m
RAMP_TIME = 0.3  # s, a full stroke at the rate limit
BODY = Material(young=70e3, poisson=0.05, density=1000.0)  # density replaced below
BOTTOM = Material(young=5e6, poisson=0.49, density=1000.0)
N_STATE_POINTS = 20

# Leg name -> (sign along x, sign along y): front legs toward +x.
LEGS = {"front_left": (1, 1), "front_right": (1, -1), "rear_left": (-1, 1), "rear_right": (-1, -1)}
CAVITIES = ("centre", *LEGS)  # command order of the FEM cavities and the proxy groups


def _leg_axis(leg: str) -> np.ndarray:
    sx, sy = LEGS[leg]
    return np.array([sx * np.cos(LEG_ANGLE), sy * np.sin(LEG_ANGLE), 0.0])


def _leg_root(leg: str) -> np.ndarray:
    sx, sy = LEGS[leg]
    return np.array([sx * SPINE_HALF, sy * CONNECTOR, 0.0])


def multigait_body() -> SlabBody:
    """The footprint (spine + four legs) with its bottom layer."""
    limbs = [Limb("spine", (-SPINE_HALF, 0.0), (SPINE_HALF, 0.0), SPINE_WIDTH)]
    for leg in LEGS:
        start = _leg_root(leg) - LEG_OVERLAP * _leg_axis(leg)
        end = _leg_root(leg) + LEG_LENGTH * _leg_axis(leg)
        limbs.append(Limb(leg, tuple(start[:2]), tuple(end[:2]), LEG_WIDTH))
    return SlabBody(tuple(limbs), THICKNESS, BOTTOM_THICKNESS, BOTTOM)


def multigait_cavities() -> tuple[Cavity, ...]:
    """The five cavities, centre first, each filled to its largest volume in 0.3 s."""
    cavities = [
        Cavity(
            "centre",
            "spine",
            height=CAVITY_HEIGHT,
            volume_max=VOLUME_MAX["centre"],
            rate=VOLUME_MAX["centre"] / RAMP_TIME,
            **SPINE_CAVITY,
        )
    ]
    for leg in LEGS:
        cavities.append(
            Cavity(
                leg,
                leg,
                height=CAVITY_HEIGHT,
                volume_max=VOLUME_MAX["leg"],
                rate=VOLUME_MAX["leg"] / RAMP_TIME,
                **LEG_CAVITY,
            )
        )
    return tuple(cavities)


def _layers(width: float, cavity_width: float) -> list[tuple[float, float, float, float]]:
    """(E Pa, width m, z0 m, z1 m) of the strips of a cross-section."""
    strips = [(BOTTOM.young, width, 0.0, BOTTOM_THICKNESS)]
    z0, z1 = CAVITY_HEIGHT
    strips.append((BODY.young, width - cavity_width, z0, z1))
    strips.append((BODY.young, width, z1, THICKNESS))
    return strips


def section_stiffness(width: float, cavity_width: float = 0.0) -> tuple[float, float]:
    """(E·I N·m², neutral-axis height m) of the layered section for out-of-plane bending."""
    strips = _layers(width, cavity_width)
    ea = sum(e * w * (z1 - z0) for e, w, z0, z1 in strips)
    z_na = sum(e * w * (z1 - z0) * (z0 + z1) / 2 for e, w, z0, z1 in strips) / ea
    ei = sum(e * w * ((z1 - z_na) ** 3 - (z0 - z_na) ** 3) / 3 for e, w, z0, z1 in strips)
    return ei, z_na


def _beam_stiffness(width: float, length: float, cavity_width: float, cavity_length: float):
    """Effective E (Pa) of a ``width`` × THICKNESS rectangle giving the beam's E·I, the
    compliance averaged over the cavity's part of the length and the solid rest."""
    ei_solid, _ = section_stiffness(width)
    ei_cavity, _ = section_stiffness(width, cavity_width)
    compliance = (cavity_length / ei_cavity + (length - cavity_length) / ei_solid) / length
    return 1.0 / compliance / (width * THICKNESS**3 / 12.0)


def extruded_surface(body: SlabBody, spacing: float = 0.002) -> SurfaceMesh:
    """Closed triangle surface of the footprint, pixelated on a ``spacing`` (m) grid and
    extruded from z = 0 to the body's thickness: top and bottom faces, and side walls
    along the pixel boundary."""
    low, high = body.bounds()
    n = np.ceil((high - low) / spacing).astype(int)
    origin = (low + high) / 2 - n * spacing / 2
    centres = (
        origin
        + (np.stack(np.meshgrid(np.arange(n[0]), np.arange(n[1]), indexing="ij"), -1) + 0.5)
        * spacing
    )
    inside = body.contains(centres)
    corner_id = -np.ones((n[0] + 1, n[1] + 1), dtype=np.int64)
    used = np.zeros_like(corner_id, dtype=bool)
    for di in (0, 1):
        for dj in (0, 1):
            used[di : di + n[0], dj : dj + n[1]] |= inside
    corner_id[used] = np.arange(used.sum())
    ij = np.argwhere(used)
    xy = origin + ij * spacing
    m = len(ij)
    vertices = np.vstack(
        [np.column_stack([xy, np.zeros(m)]), np.column_stack([xy, np.full(m, body.thickness)])]
    )
    faces = []
    for i, j in np.argwhere(inside):
        a, b = corner_id[i, j], corner_id[i + 1, j]
        c, d = corner_id[i + 1, j + 1], corner_id[i, j + 1]
        faces += [(a, c, b), (a, d, c), (a + m, b + m, c + m), (a + m, c + m, d + m)]
        # Side walls where the neighbour pixel is outside, counter-clockwise from outside.
        for (ni, nj), (p, q) in (
            ((i - 1, j), (d, a)),
            ((i + 1, j), (b, c)),
            ((i, j - 1), (a, b)),
            ((i, j + 1), (c, d)),
        ):
            outside = not (0 <= ni < n[0] and 0 <= nj < n[1]) or not inside[ni, nj]
            if outside:
                faces += [(p, q, q + m), (p, q + m, p + m)]
    return SurfaceMesh(vertices=vertices, faces=np.array(faces))


def multigait_design(n_segments: int = 4) -> RobotDesign:
    """The Multigait: body, cavities, surface mesh and the beam proxy (module docstring).

    Args:
        n_segments: proxy segments per leg; the spine halves get ``n_segments - 1``.
    """
    body = multigait_body()
    cavities = multigait_cavities()
    surface = extruded_surface(body)
    _, z_axis = section_stiffness(SPINE_WIDTH)
    down = (0.0, 0.0, -1.0)

    def dof(group: str) -> tuple[BendingDoF, ...]:
        kappa = CURVATURE_MAX[group]
        return (BendingDoF(toward=down, curvature_max=kappa, curvature_rate=kappa / RAMP_TIME),)

    spine_cavity = SPINE_CAVITY["span"][1] - SPINE_CAVITY["span"][0]
    leg_cavity = LEG_CAVITY["span"][1] - LEG_CAVITY["span"][0]
    spine_young = _beam_stiffness(SPINE_WIDTH, 2 * SPINE_HALF, SPINE_CAVITY["width"], spine_cavity)
    leg_young = _beam_stiffness(LEG_WIDTH, LEG_LENGTH, LEG_CAVITY["width"], leg_cavity)
    # Mass by footprint area: the spine's rectangle, the legs' bars outside it.
    spine_area = 2 * SPINE_HALF * SPINE_WIDTH
    leg_area = LEG_LENGTH * LEG_WIDTH
    total = spine_area + 4 * leg_area
    spine_mass = MASS * spine_area / total / 2
    leg_mass = MASS * leg_area / total
    connector_mass = 0.1 * leg_mass  # the leg's root, carried by the connector
    common = dict(radius_start=z_axis, radius_end=z_axis)
    beams = [
        Beam(
            "spine_front",
            SPINE_HALF,
            max(n_segments - 1, 1),
            spine_young,
            spine_mass,
            section_size=(SPINE_WIDTH, THICKNESS),
            dofs=dof("centre"),
            start=(0.0, 0.0, z_axis),
            axis=(1.0, 0.0, 0.0),
            **common,
        ),
        Beam(
            "spine_rear",
            SPINE_HALF,
            max(n_segments - 1, 1),
            spine_young,
            spine_mass,
            section_size=(SPINE_WIDTH, THICKNESS),
            dofs=dof("centre"),
            parent="spine_front",
            from_start=True,
            axis=(-1.0, 0.0, 0.0),
            **common,
        ),
    ]
    for leg, (sx, sy) in LEGS.items():
        beams.append(
            Beam(
                f"connector_{leg}",
                CONNECTOR,
                1,
                spine_young,
                connector_mass,
                section_size=(SPINE_WIDTH, THICKNESS),
                parent="spine_front" if sx > 0 else "spine_rear",
                axis=(0.0, float(sy), 0.0),
                **common,
            )
        )
        beams.append(
            Beam(
                f"leg_{leg}",
                LEG_LENGTH,
                n_segments,
                leg_young,
                leg_mass - connector_mass,
                section_size=(LEG_WIDTH, THICKNESS),
                dofs=dof("leg"),
                parent=f"connector_{leg}",
                axis=tuple(_leg_axis(leg)),
                **common,
            )
        )
    solid = _solid_volume(body, cavities)
    return RobotDesign(
        name="Multigait",
        material=Material(BODY.young, BODY.poisson, MASS / solid),
        mass=MASS,
        beams=tuple(beams),
        surface=surface,
        body=SlabBody(
            body.limbs,
            body.thickness,
            body.bottom_thickness,
            Material(BOTTOM.young, BOTTOM.poisson, MASS / solid),
        ),
        cavities=cavities,
        floating=True,
        friction=0.7,
        n_state_points=N_STATE_POINTS,
    )


def _solid_volume(body: SlabBody, cavities: tuple[Cavity, ...], spacing: float = 2e-4) -> float:
    """Volume of the body without its cavities (footprint area by pixel count), m³."""
    low, high = body.bounds()
    x = np.arange(low[0], high[0], spacing) + spacing / 2
    y = np.arange(low[1], high[1], spacing) + spacing / 2
    area = body.contains(np.stack(np.meshgrid(x, y, indexing="ij"), -1)).sum() * spacing**2
    return area * body.thickness - sum(cavity.volume for cavity in cavities)


def multigait_scene() -> Scene:
    """The floor at z = 0 with gravity −9.81 m/s² along z; no objects."""
    return Scene(
        gravity=(0.0, 0.0, -9.81), floor=Floor(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    )
