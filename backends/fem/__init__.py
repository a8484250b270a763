"""FEM backend: corotational linear or quadratic tetrahedra, implicit Euler (numpy/scipy).

from softproxy_bench.backends.fem import TetMesh, Material, FEMSimulation
mesh = TetMesh.box(size=(0.3, 0.03, 0.03), cells=(40, 4, 4))
sim = FEMSimulation(mesh, Material(young=1e7, poisson=0.3, density=1000.0),
                    fixed=mesh.nodes[:, 0] < 1e-9, gravity=(0.0, 0.0, -9.81), dt=0.01)
sim.solve_static()   # or sim.step()
sim.positions        # (N, 3) m

Quadratic (10-node) tets: ``mesh = QuadraticTetMesh(TetMesh.box(...))``, the rest as above.
"""

from softproxy_bench.design import Material

from .elasticity import Corotational, ElasticState, StiffnessAssembler, polar_rotations
from .integrator import FEMSimulation, FEMSnapshot, SimulationDiverged, StepSystem
from .linsolve import LinearSolver, available_solvers, default_solver, make_solver
from .mesh import TetMesh
from .quadratic import QuadraticCorotational, QuadraticStiffnessAssembler
from .quadratic_mesh import QuadraticTetMesh

__all__ = [
    "Corotational",
    "ElasticState",
    "FEMSimulation",
    "FEMSnapshot",
    "LinearSolver",
    "Material",
    "QuadraticCorotational",
    "QuadraticStiffnessAssembler",
    "QuadraticTetMesh",
    "SimulationDiverged",
    "StepSystem",
    "StiffnessAssembler",
    "TetMesh",
    "available_solvers",
    "default_solver",
    "make_solver",
    "polar_rotations",
]
