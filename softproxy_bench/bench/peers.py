"""Peers measured beside this project's models: MuJoCo's 3-D flex against the FEM core,
PyElastica's Cosserat rod against the beam proxies.

Each rate is the best of three batches of at least 0.3 s of wall time, the models of one
table taking their batches in turn (three rounds), so that the other load of a shared
machine falls on them alike: compare the rows of one run only, and pin one thread
(BLAS, MKL, numba) for a fair count. :func:`cantilever` and :func:`arcs` return JSON-able
numbers (a suite's ``peers`` measurement, ``benchmarks/peers.py``); :func:`cantilever_lines`
and :func:`arc_lines` render them as markdown. PyElastica is the ``peers`` extra
(``pip install -e ".[peers]"``), needed only for rod rows.

**1. Cantilever: MuJoCo flex (``flexcomp``, ``dim="3"``) against the FEM core (P1, P2).**
The beam of :mod:`~softproxy_bench.bench.cantilever` (its ``static_sag`` gives the FEM's
static sag and its ``timoshenko`` the reference): 0.3 × 0.03 × 0.03 m, E = 1e7 Pa,
ν = 0.3, ρ = 1000 kg/m³, every node of the x = 0 face clamped, gravity 9.81 m/s² along −z;
the sag is the tip's on the beam axis, (L, a/2, a/2). The four rows of one node count
share the node grid: P1 tets on its cells, P2 tets on cells twice its spacing (mid-edge
nodes filling the grid), the flex's vertices on it with ``dof="full"`` (three DOFs per
vertex, linear tets, Saint Venant–Kirchhoff) or ``dof="quadratic"`` with ``cellcount``
half the grid, whose 27-node hexahedral cells put their DOFs on the same grid
(``order · cellcount + 1`` nodes per axis, the vertices
interpolated). Facts relied on (MuJoCo 4.1 reference,
https://mujoco.readthedocs.io/en/stable/XMLreference.html): ``#body-flexcomp-dof``,
``#body-flexcomp-cellcount`` and ``#flexcomp-pin`` for the node lattice and its pins;
``#flex-elasticity`` for the material law and ``#flex-elasticity-damping`` (Rayleigh, s);
elasticity needs ``integrator="discrete"``, implicit in M + hD + h²K (MuJoCo 4.1 refuses
to compile it under ``implicit`` and ``implicitfast``;
https://github.com/google-deepmind/mujoco/blob/main/doc/skills/deformables/SKILL.md).

- Load: the docs give each flexcomp body ``mass`` / (number of points) (``#body-flexcomp-mass``);
  measured here, ``dof="full"`` does that (the clamped points' share is lost, the faces and
  the tip carry as much as the interior) and ``dof="quadratic"`` spreads Simpson weights
  over the nodes, renormalized over the free ones (the clamped layer's 1/(6 n_x) of the
  weight lands on the free nodes). Both are corrected: each free body gets its consistent
  share of ρ V (a P1 vertex a quarter of its tets' volumes, a Q2 node its Simpson weight,
  the FEM's own lumpings); the column "flexcomp's masses" is the sag without that.
- Statics: the FEM's ``solve_static`` (Newton, tol 1e-10). The flex has no static solver: it
  steps at h = 1 s (``discrete`` is implicit in the stiffness, so a step far beyond the
  beam's period is a damped Newton step of the static problem) until the tip moves by
  less than 1e-9 of its sag in one step; at the coarsest grid a dynamic settling at
  dt = 0.01 s (until the tip is slower than 1e-6 m/s) is printed beside it as a check.
- Speed: dynamics from rest at dt = 0.01 s, which both take stably (implicit Euler): the
  FEM with its defaults (Rayleigh α = 0.1 1/s, β = 0.1 s, PARDISO, a fresh factorization
  every step), the flex with ``damping`` = 0.1 s (= β) and the Newton solver.
- δ* is the 3-D limit: the Richardson extrapolation (``fem_convergence.richardson``) of the
  three P2 rows, and the same of the three quadratic-flex rows as a cross-check.

**2. Arc: PyElastica's Cosserat rod against the beam proxies (MuJoCo, pybullet).** One
uniform round beam, L = 0.1 m, r = 0.01 m, E = 3e6 Pa, ρ = 1000 kg/m³ (E·I = 0.0236 N·m²,
ρA = 0.314 kg/m), clamped at its root along +x, weightless, bent by a constant rest
curvature κ = 15 1/m toward +y, ramped at 200 1/(m·s) in every model; the tip against the
analytical arc (``tests/analytical.arc``). The proxy is a single-beam design of the
project's API (``RobotDesign`` with one ``Beam`` and one ``BendingDoF``, the pre-curvature
its command), not the tapered two-half Trunk, so that length, E·I and mass per length are
the rod's. The proxies settle for 3 s at dt = 0.01 s and at the largest dt each accepts
(``max_dt``: MuJoCo's twice the hinges' damping time, 0.1 s; pybullet's, implicit in the
stiffness, the command's full ramp, 0.2 s); the rod is a ``CosseratRod.straight_rod`` (its
shear modulus E/3, ν = 0.5) clamped by ``OneEndFixedBC``, damped by
``AnalyticalLinearDamper`` (200 1/s) and stepped by ``PositionVerlet`` (explicit) at dt =
0.8 ℓ / √(E/ρ), ℓ = L/n the element length, until its tip is slower than 1e-6 m/s; a run at
dt = ℓ / √(E/ρ) for 0.05 s shows where it stops being stable (PyElastica,
https://github.com/GazzolaLab/PyElastica: ``elastica/rod``, ``elastica/dissipation.py``,
``elastica/boundary_conditions.py``). The real-time factor (RTF) is simulated time / wall
time of stepping alone (the proxies in calls of 100 steps).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from softproxy_bench.backends.fem import FEMSimulation, QuadraticTetMesh, TetMesh
from softproxy_bench.backends.mujoco import MujocoProxy
from softproxy_bench.backends.pybullet import PybulletProxy
from softproxy_bench.bench.cantilever import (
    GRAVITY,
    LENGTH,
    SIDE,
    richardson,
    static_sag,
    timoshenko,
)
from softproxy_bench.design import Beam, BendingDoF, Material, RobotDesign, Scene
from softproxy_bench.tasks.trunk_design import tapered_cylinder_surface

__all__ = [
    "GRIDS",
    "PROXY_SEGMENTS",
    "ROD_ELEMENTS",
    "arc_lines",
    "arcs",
    "cantilever",
    "cantilever_lines",
]

# Part 1: the cantilever.
MATERIAL = Material(young=1e7, poisson=0.3, density=1000.0)
GRIDS = ((21, 3, 3), (41, 5, 5), (81, 9, 9))  # nodes per axis, shared by the four models
DT = 0.01  # s, the dynamics' time step
BETA = 0.1  # s, stiffness-proportional damping (FEMSimulation's default β)
STATIC_DT = 1.0  # s, the flex's quasi-static step
FLEX_RADIUS = 5e-4  # m, the flex's collision radius (its contacts are off)
# Part 2: the arc.
ROD_LENGTH, ROD_RADIUS, ROD_YOUNG, ROD_DENSITY = 0.1, 0.01, 3e6, 1000.0
KAPPA, KAPPA_MAX, KAPPA_RATE = 15.0, 20.0, 200.0  # 1/m, 1/m, 1/(m·s)
PROXY_SEGMENTS = (7, 20, 50)  # 7: a Trunk half's
ROD_ELEMENTS = (20, 50, 100)  # PyElastica recommends starting at 40-50
REFERENCE_ELEMENTS = 50  # the rod the proxies' RTFs are divided by
CFL = 0.8  # PyElastica's dt over the element's axial wave time ℓ / √(E/ρ)
ROD_DAMPING = 200.0  # 1/s, PyElastica's uniform damping constant
PROXY_SETTLE = 3.0  # s
SPEED_TOL = 1e-6  # m/s, a tip slower than this has settled
PROXIES = {"MuJoCo proxy": MujocoProxy, "pybullet proxy": PybulletProxy}


Stepper = tuple[Callable[[], None], int]  # a call that steps, and how many steps it takes


def interleaved_rates(steppers: list[Stepper]) -> list[float]:
    """Best rate, steps/s, of each stepper over three rounds; in each round every stepper
    runs one batch (at least 0.3 s of wall time and two calls) in turn, so that the other
    load of a shared machine falls on the models of one table alike."""
    best = [0.0] * len(steppers)
    for _ in range(3):
        for k, (step, per_call) in enumerate(steppers):
            calls, start = 0, time.perf_counter()
            while calls < 2 or time.perf_counter() - start < 0.3:
                step()
                calls += 1
            best[k] = max(best[k], calls * per_call / (time.perf_counter() - start))
    return best


# Part 1 ------------------------------------------------------------------------------------


def flex_model(dof: str, grid: tuple[int, int, int], damping: float = BETA) -> mujoco.MjModel:
    """The cantilever as a 3-D flexcomp of ``grid`` vertices (and, quadratic, nodes)."""
    spacing = [size / (n - 1) for size, n in zip((LENGTH, SIDE, SIDE), grid, strict=True)]
    cells = f'cellcount="{" ".join(str((n - 1) // 2) for n in grid)}"' if dof == "quadratic" else ""
    volume = LENGTH * SIDE * SIDE
    xml = f"""
    <mujoco model="cantilever">
      <option timestep="{DT}" integrator="discrete" solver="Newton" gravity="0 0 {-GRAVITY}"/>
      <worldbody>
        <flexcomp name="beam" type="grid" dim="3" dof="{dof}" {cells}
            count="{" ".join(map(str, grid))}" spacing="{" ".join(map(str, spacing))}"
            pos="{LENGTH / 2} {SIDE / 2} {SIDE / 2}" radius="{FLEX_RADIUS}"
            mass="{MATERIAL.density * volume}">
          <pin gridrange="0 0 0 0 {grid[1] - 1} {grid[2] - 1}"/>
          <elasticity young="{MATERIAL.young}" poisson="{MATERIAL.poisson}" damping="{damping}"/>
          <contact contype="0" conaffinity="0" selfcollide="none"/>
        </flexcomp>
      </worldbody>
    </mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def consistent_masses(model: mujoco.MjModel, dof: str, grid: tuple[int, int, int]) -> np.ndarray:
    """(nbody,) each body's consistent share of the beam's mass ρ V, kg (the world's: the
    clamped points'): a vertex a quarter of its tets' volumes, a Q2 node its tensor
    product of Simpson weights (1, 4, 2, 4, …, 1)/(6 n) per axis."""
    masses = np.zeros(model.nbody)
    rho, volume = MATERIAL.density, LENGTH * SIDE * SIDE
    if dof == "quadratic":
        nodes = np.array(model.flex_node0).reshape(-1, 3)
        weight = np.ones(len(nodes))
        for axis, n in enumerate(grid):
            simpson = np.where(np.arange(n) % 2 == 1, 4.0, 2.0)
            simpson[[0, -1]] = 1.0
            spacing = np.ptp(nodes[:, axis]) / (n - 1)
            index = np.rint((nodes[:, axis] - nodes[:, axis].min()) / spacing).astype(int)
            weight *= simpson[index] / simpson.sum()
        np.add.at(masses, np.array(model.flex_nodebodyid), rho * volume * weight)
    else:
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        tets = np.array(model.flex_elem).reshape(-1, 4)
        p = data.flexvert_xpos[tets]
        edges = p[:, 1:] - p[:, :1]
        tet_volumes = np.abs(np.linalg.det(edges)) / 6
        per_vertex = np.zeros(model.nflexvert)
        np.add.at(per_vertex, tets.ravel(), np.repeat(rho * tet_volumes / 4, 4))
        np.add.at(masses, np.array(model.flex_vertbodyid), per_vertex)
    if not math.isclose(masses.sum(), rho * volume, rel_tol=1e-9):
        raise ValueError(f"consistent masses sum to {masses.sum()} kg, not {rho * volume}")
    return masses


def tip_vertex(model: mujoco.MjModel, data: mujoco.MjData) -> int:
    """The flex vertex at (L, a/2, a/2)."""
    mujoco.mj_forward(model, data)
    distance = np.linalg.norm(data.flexvert_xpos - [LENGTH, SIDE / 2, SIDE / 2], axis=1)
    if distance.min() > 1e-9:
        raise ValueError("no flex vertex on the tip's axis")
    return int(np.argmin(distance))


def quasi_static(model: mujoco.MjModel, data: mujoco.MjData, tip: int, rest: float) -> float:
    """Step at h = STATIC_DT until the tip's height changes by < 1e-9 of the sag; the sag, m."""
    model.opt.timestep = STATIC_DT
    sag = 0.0
    for _ in range(100):
        mujoco.mj_step(model, data)
        previous, sag = sag, rest - float(data.flexvert_xpos[tip, 2])
        if abs(sag - previous) < 1e-9 * abs(sag):
            model.opt.timestep = DT
            return sag
    raise RuntimeError("the flex's quasi-static steps did not converge")


def dynamic_settle(model: mujoco.MjModel, tip: int) -> tuple[float, float]:
    """(sag m, simulated time s) of a settling from rest at DT, until the tip is slower
    than SPEED_TOL for 5 steps in a row."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rest, slow = data.flexvert_xpos[tip].copy(), 0
    before = rest.copy()
    while data.time < 60.0:
        mujoco.mj_step(model, data)
        speed = np.linalg.norm(data.flexvert_xpos[tip] - before) / DT
        before = data.flexvert_xpos[tip].copy()
        slow = slow + 1 if speed < SPEED_TOL else 0
        if slow == 5:
            return float(rest[2] - before[2]), float(data.time)
    raise RuntimeError("the flex did not settle in 60 s")


def flex_case(dof: str, grid: tuple[int, int, int], check: bool) -> tuple[dict, Stepper]:
    """A flex's static sag (consistent and flexcomp's own masses), and its dynamics from
    rest to time."""
    model = flex_model(dof, grid)
    own = model.body_mass.copy()
    model.body_mass[:] = consistent_masses(model, dof, grid)
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)
    tip = tip_vertex(model, data)
    rest = float(data.flexvert_xpos[tip, 2])
    sag = quasi_static(model, data, tip, rest)
    row = {"model": f"flex {dof}", "nodes": int(np.prod(grid)), "sag": sag, "dofs": int(model.nv)}
    row["h"] = LENGTH / (grid[0] - 1)
    row["grid"] = (
        "×".join(str((n - 1) // 2) for n in grid) + " cells"
        if dof == "quadratic"
        else ("×".join(map(str, grid)) + " vertices")
    )
    if check:
        row["dynamic"] = dynamic_settle(model, tip)
    # flexcomp's own masses, continued from the consistent equilibrium (a unique one).
    model.body_mass[:] = own
    mujoco.mj_setConst(model, data)
    row["own_sag"] = quasi_static(model, data, tip, rest)
    model.body_mass[:] = consistent_masses(model, dof, grid)
    mujoco.mj_setConst(model, data)
    row["static_warnings"] = data.warning.number.copy()  # mj_resetData clears them
    mujoco.mj_resetData(model, data)
    row["data"] = data
    return row, (lambda: mujoco.mj_step(model, data), 1)


def fem_case(element: str, grid: tuple[int, int, int]) -> tuple[dict, Stepper]:
    """The FEM's static sag on ``grid`` (fem_convergence.solve), and its dynamics from rest
    to time."""
    along = (grid[0] - 1) // (2 if element == "P2" else 1)
    static = static_sag(element, along, MATERIAL)
    linear = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=static["cells"])
    mesh = QuadraticTetMesh(linear) if element == "P2" else linear
    fixed = mesh.nodes[:, 0] < 1e-9
    sim = FEMSimulation(mesh, MATERIAL, fixed=fixed, gravity=(0.0, 0.0, -GRAVITY), dt=DT)
    sim.step()  # the first step's one-off work out of the timing
    row = {
        "model": f"FEM {element}",
        "grid": "×".join(map(str, static["cells"])) + " cells",
        "nodes": int(mesh.n_nodes),
        "dofs": 3 * int((~fixed).sum()),
        "sag": static["sag"],
        "h": LENGTH / (grid[0] - 1),
    }
    return row, (sim.step, 1)


def number(value: float) -> str:
    """Three significant digits, without an exponent from 100 on."""
    return f"{float(f'{value:.3g}'):.0f}" if value >= 100 else f"{value:.3g}"


def percent(value: float, reference: float) -> str:
    return f"{100 * (value / reference - 1):+.2f} %"


def limit(rows: list[dict], model: str) -> float | None:
    """δ*, m: the Richardson limit of a model's three rows (None with fewer rows, or
    when they are not monotone)."""
    mine = [r for r in rows if r["model"] == model]
    if len(mine) < 3:
        return None
    h, sag = (np.array([r[key] for r in mine[-3:]]) for key in ("h", "sag"))
    fit = richardson(h, sag)
    return None if fit is None else fit[0]


def cantilever(grids: tuple[tuple[int, int, int], ...] = GRIDS) -> dict:
    """Part 1's numbers: Timoshenko's sag, one row per model and node grid (sag, m; steps
    per second; the flex's dynamic check on the first grid and its MuJoCo warnings), and
    the 3-D limits δ* of the P2 and quadratic-flex rows (None with fewer than 3 grids)."""
    rows = []
    for k, grid in enumerate(grids):
        cases = [fem_case("P1", grid), fem_case("P2", grid)]
        cases += [flex_case("full", grid, k == 0), flex_case("quadratic", grid, k == 0)]
        rates = interleaved_rates([stepper for _, stepper in cases])
        for (row, _), rate in zip(cases, rates, strict=True):
            row["rate"] = rate
            if "data" in row:
                numbers = row.pop("data").warning.number + row.pop("static_warnings")
                row["warnings"] = [mujoco.mjtWarning(int(w)).name for w in np.flatnonzero(numbers)]
            rows.append(row)
        del cases  # the finest meshes' factorizations are large
    return {
        "timoshenko": timoshenko(MATERIAL),
        "rows": rows,
        "star": limit(rows, "FEM P2"),
        "star_flex": limit(rows, "flex quadratic"),
    }


def cantilever_lines(result: dict) -> list[str]:
    """Part 1 as markdown: the rows, and the FEM's ratios to the flex at matched nodes."""
    reference, rows = result["timoshenko"], result["rows"]
    star, star_flex = result["star"], result["star_flex"]
    lines = [
        f"Timoshenko δ = {1e3 * reference:.4f} mm. "
        + (
            f"3-D limit δ* = {1e3 * star:.4f} mm ({percent(star, reference)}) from the P2 rows; "
            f"{1e3 * star_flex:.4f} mm from the quadratic-flex rows."
            if star is not None and star_flex is not None
            else "3-D limit δ*: needs three resolutions."
        ),
        "",
        "| model | grid | nodes | free DOFs | sag (mm) | vs Timoshenko | vs δ* "
        "| flexcomp's masses: vs Timoshenko | steps/s (dt = 0.01 s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        own = percent(r["own_sag"], reference) if "own_sag" in r else "–"
        vs_star = "–" if star is None else percent(r["sag"], star)
        lines.append(
            f"| {r['model']} | {r['grid']} | {r['nodes']} | {r['dofs']} | {1e3 * r['sag']:.4f} "
            f"| {percent(r['sag'], reference)} | {vs_star} | {own} | {number(r['rate'])} |"
        )
    target, label = (star, "δ*") if star is not None else (reference, "Timoshenko")
    lines += [
        "",
        f"Ratios at matched node counts (errors against {label}; > 1: the FEM's error is "
        "larger, or the FEM steps faster):",
        "",
        "| nodes | P2 error ÷ flex-quadratic error | P2 ÷ flex-quadratic steps/s "
        "| P1 error ÷ flex-full error | P1 ÷ flex-full steps/s |",
        "|---|---|---|---|---|",
    ]
    accuracy, speed = [], []  # P2 against the quadratic flex, per node count
    for nodes in dict.fromkeys(r["nodes"] for r in rows):
        by = {r["model"]: r for r in rows if r["nodes"] == nodes}

        def error(name: str, by=by) -> float:
            return abs(by[name]["sag"] / target - 1)

        accuracy.append(error("FEM P2") / error("flex quadratic"))
        speed.append(by["FEM P2"]["rate"] / by["flex quadratic"]["rate"])
        lines.append(
            f"| {nodes} | {accuracy[-1]:.2f} | {speed[-1]:.2f} "
            f"| {error('FEM P1') / error('flex full'):.2f} "
            f"| {by['FEM P1']['rate'] / by['flex full']['rate']:.2f} |"
        )
    lines += [
        "",
        f"In short: at matched node counts P2's sag error against {label} is "
        f"{min(accuracy):.2f}–{max(accuracy):.2f} times the quadratic flex's, and P2 takes "
        f"{min(speed):.2f}–{max(speed):.2f} times its steps per second.",
        "",
    ]
    for r in rows:
        if "dynamic" in r:
            sag, settled = r["dynamic"]
            lines.append(
                f"Check, {r['model']} {r['grid']}: settled dynamically at dt = 0.01 s in "
                f"{settled:.2f} s simulated, sag {1e3 * sag:.4f} mm against the quasi-static "
                f"{1e3 * r['sag']:.4f} mm."
            )
    warned = [
        f"{r['model']} {r['grid']}: {', '.join(r['warnings'])}" for r in rows if r.get("warnings")
    ]
    lines.append("MuJoCo warnings: " + ("; ".join(warned) if warned else "none."))
    return lines


# Part 2 ------------------------------------------------------------------------------------


def rod_design(n_segments: int) -> RobotDesign:
    """The rod as a clamped single-beam proxy, its one DoF a curvature toward +y."""
    area = math.pi * ROD_RADIUS**2
    beam = Beam(
        name="rod",
        length=ROD_LENGTH,
        n_segments=n_segments,
        young=ROD_YOUNG,
        mass=ROD_DENSITY * area * ROD_LENGTH,
        radius_start=ROD_RADIUS,
        radius_end=ROD_RADIUS,
        section_radius=ROD_RADIUS,
        dofs=(
            BendingDoF(toward=(0.0, 1.0, 0.0), curvature_max=KAPPA_MAX, curvature_rate=KAPPA_RATE),
        ),
    )
    return RobotDesign(
        name="rod",
        material=Material(young=ROD_YOUNG, poisson=0.45, density=ROD_DENSITY),
        mass=beam.mass,
        beams=(beam,),
        surface=tapered_cylinder_surface(ROD_LENGTH, ROD_RADIUS, ROD_RADIUS),
    )


def arc_tip() -> np.ndarray:
    """The analytical arc's tip, m: the root along +x, bending toward +y at κ over L."""
    turn = KAPPA * ROD_LENGTH
    return np.array([math.sin(turn), 1.0 - math.cos(turn), 0.0]) / KAPPA


def proxy_case(name: str, n_segments: int, dt: float) -> tuple[dict, Stepper, Callable]:
    """A proxy's tip error after PROXY_SETTLE s and its residual tip speed; its stepping
    (100 steps a call) to time, and its close()."""
    sim = PROXIES[name](rod_design(n_segments), Scene(gravity=(0.0, 0.0, 0.0)), dt)
    sim.actuate(np.array([KAPPA]))
    sim.step(round(PROXY_SETTLE / dt))
    tip = sim.skeleton_points()[-1].copy()
    sim.step(1)
    speed = float(np.linalg.norm(sim.skeleton_points()[-1] - tip)) / dt
    row = {
        "model": name,
        "n": f"{n_segments} segments",
        "dt": dt,
        "error": float(np.linalg.norm(tip - arc_tip())),
        "speed": speed,
    }
    return row, (lambda: sim.step(100), 100), sim.close


def _elastica() -> Any:
    """PyElastica, or an ImportError that says how to install it."""
    try:
        import elastica
    except ImportError as err:
        raise ImportError(
            'the PyElastica rows need the "peers" extra: pip install -e ".[peers]"'
        ) from err
    return elastica


def rod_simulation(n_elements: int, dt: float) -> tuple[Callable[[float], float], Any]:
    """(a call that steps from time t and returns t + dt, the rod) of the clamped rod at
    rest."""
    ea = _elastica()

    class RodSimulator(ea.BaseSystemCollection, ea.Constraints, ea.Damping):
        """PyElastica's simulator with boundary conditions and damping."""

    simulator = RodSimulator()
    rod = ea.CosseratRod.straight_rod(
        n_elements,
        np.zeros(3),
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),  # d1 = +z: a rest curvature about d1 bends toward +y
        ROD_LENGTH,
        ROD_RADIUS,
        ROD_DENSITY,
        youngs_modulus=ROD_YOUNG,
    )
    simulator.append(rod)
    simulator.constrain(rod).using(
        ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,)
    )
    simulator.dampen(rod).using(
        ea.AnalyticalLinearDamper, uniform_damping_constant=ROD_DAMPING, time_step=dt
    )
    simulator.finalize()
    stepper = ea.PositionVerlet()
    do_step, stages = ea.extend_stepper_interface(stepper, simulator)
    return (lambda t: do_step(stepper, stages, simulator, t, dt)), rod


def clamped_polygon_tip(n_elements: int) -> np.ndarray:
    """The tip, m, of the rod's own discrete equilibrium: its first element held along +x by
    the clamp, each of the n − 1 interior nodes turning the next element by κℓ."""
    length = ROD_LENGTH / n_elements
    angles = KAPPA * length * np.arange(n_elements)
    return length * np.array([np.cos(angles).sum(), np.sin(angles).sum(), 0.0])


def elastica_case(n_elements: int) -> tuple[dict, Stepper]:
    """The rod's tip error once settled, its simulated time, and the run at the element's
    wave time ℓ / √(E/ρ) (diverged or not); its stepping (100 steps a call) to time."""
    wave = ROD_LENGTH / n_elements / math.sqrt(ROD_YOUNG / ROD_DENSITY)
    dt = CFL * wave
    step, rod = rod_simulation(n_elements, dt)
    t, slow = 0.0, 0
    while slow < 5:
        for _ in range(100):
            # The rest curvature ramps at the proxies' rate, then holds.
            rod.rest_kappa[0, :] = min(KAPPA, KAPPA_RATE * t)
            t = step(t)
        speed = float(np.linalg.norm(rod.velocity_collection[:, -1]))
        slow = slow + 1 if speed < SPEED_TOL else 0
        if not np.isfinite(rod.position_collection).all() or t > 2.0:
            raise RuntimeError(f"PyElastica, {n_elements} elements, did not settle")
    tip, settled = rod.position_collection[:, -1].copy(), t
    clock = [t]

    def hundred() -> None:
        for _ in range(100):
            clock[0] = step(clock[0])

    # Stability: the element's wave time for 0.05 s, from rest.
    step_wave, rod = rod_simulation(n_elements, wave)
    t = 0.0
    for _ in range(round(0.05 / wave)):
        rod.rest_kappa[0, :] = min(KAPPA, KAPPA_RATE * t)
        t = step_wave(t)
    position = rod.position_collection
    diverged = not (np.isfinite(position).all() and np.abs(position).max() < 2 * ROD_LENGTH)
    diverged = diverged or float(np.linalg.norm(rod.velocity_collection[:, -1])) > 10.0
    row = {
        "model": "PyElastica rod",
        "n": f"{n_elements} elements",
        "dt": dt,
        "error": float(np.linalg.norm(tip - arc_tip())),
        "speed": speed,
        "settled": settled,
        "polygon": float(np.linalg.norm(tip - clamped_polygon_tip(n_elements))),
        "unstable": diverged,
        "wave": wave,
    }
    return row, (hundred, 100)


def arcs(
    segments: tuple[int, ...] = PROXY_SEGMENTS, elements: tuple[int, ...] = ROD_ELEMENTS
) -> dict:
    """Part 2's numbers: the analytical tip (m), the proxies' rows (each backend at ``DT``
    and at its largest dt) and PyElastica's (none for no ``elements``: then PyElastica is
    not needed): tip error, m; residual tip speed, m/s; steps per second."""
    cases, closers = [], []
    for name, backend in PROXIES.items():
        for n in segments:
            largest = backend.max_dt(rod_design(n), Scene(gravity=(0.0, 0.0, 0.0)))
            for dt in sorted({DT, largest}):
                row, stepper, close = proxy_case(name, n, dt)
                cases.append((row, stepper))
                closers.append(close)
    cases += [elastica_case(n) for n in elements]
    for (row, _), rate in zip(cases, interleaved_rates([c[1] for c in cases]), strict=True):
        row["rate"] = rate
    for close in closers:
        close()
    return {
        "tip": arc_tip().tolist(),
        "rows": [row for row, _ in cases if row["model"] != "PyElastica rod"],
        "rods": [row for row, _ in cases if row["model"] == "PyElastica rod"],
    }


def arc_lines(result: dict) -> list[str]:
    """Part 2 as markdown: the rows, and the proxies' RTFs over PyElastica's."""
    tip, rows, rods = result["tip"], result["rows"], result["rods"]
    reference = next((r for r in rods if r["n"] == f"{REFERENCE_ELEMENTS} elements"), None)
    reference = reference or (rods[-1] if rods else None)
    base = None if reference is None else reference["rate"] * reference["dt"]
    lines = [
        f"Analytical tip ({1e3 * tip[0]:.2f}, {1e3 * tip[1]:.2f}, 0) mm. RTF ratio: the "
        + (
            f"model's RTF over PyElastica's at {reference['n']}."
            if reference is not None
            else "model's RTF over PyElastica's (no PyElastica rows in this run)."
        ),
        "",
        "| model | discretization | dt (s) | tip error (mm) | tip error / L "
        "| residual tip speed (m/s) | steps/s | RTF | RTF ÷ PyElastica's |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows + rods:
        rtf = r["rate"] * r["dt"]
        ratio = "–" if base is None else number(rtf / base)
        lines.append(
            f"| {r['model']} | {r['n']} | {r['dt']:.3g} | {1e3 * r['error']:.4f} "
            f"| {100 * r['error'] / ROD_LENGTH:.3f} % | {r['speed']:.1e} | {number(r['rate'])} "
            f"| {number(rtf)} | {ratio} |"
        )
    lines.append("")
    if base is not None:
        summary = []
        for name in PROXIES:
            mine = [r for r in rows if r["model"] == name and r["dt"] == DT]
            rtfs = [r["rate"] * r["dt"] / base for r in mine]
            summary.append(f"the {name} {number(min(rtfs))}–{number(max(rtfs))} times")
        counts = sorted({int(r["n"].split()[0]) for r in rows})
        lines += [
            f"In short: at dt = {DT:g} s, against PyElastica at {reference['n']} (RTF "
            f"{base:.3g}, tip error {1e3 * reference['error']:.2f} mm), the RTF of "
            + " and ".join(summary)
            + f" over {counts[0]}–{counts[-1]} segments.",
            "",
        ]
    moving = [r for r in rows if r["speed"] > SPEED_TOL]
    if moving:
        names = "; ".join(f"{r['model']} {r['n']} at dt = {r['dt']:g} s" for r in moving)
        why = ""
        if all(r["model"] == "MuJoCo proxy" and r["dt"] > DT for r in moving):
            why = (
                " (MuJoCo's largest dt is twice the hinges' damping time, where their implicit"
                " damping no longer decays an oscillation)"
            )
        lines.append(
            f"Still moving after {PROXY_SETTLE:g} s (tip faster than {SPEED_TOL:g} m/s): "
            f"{names}{why}."
        )
    for r in rods:
        lines.append(
            f"PyElastica, {r['n']}: settled after {r['settled']:.3f} s simulated, its tip "
            f"{1e3 * r['polygon']:.4f} mm from the equilibrium of its own discretization (the "
            "clamp holds the first element along +x, each interior node turns by κℓ: κ(L − ℓ) "
            "in all), so its error against the arc is the clamp's, first order in ℓ; at the "
            f"wave time ℓ/√(E/ρ) = {r['wave']:.3g} s (1.25 × its dt) it "
            + ("diverged within 0.05 s." if r["unstable"] else "did not diverge within 0.05 s.")
        )
    return lines
