"""Finite-element core for nearly incompressible, muscle-activated soft tissue (SI units inside).

Units: metre, kilogram, second, newton, pascal. Meshes are :class:`workbench.fem.mesh.Mesh` in metres
(element types ``hex8``, ``wedge6``, ``pyr5``, ``tet4``, VTK node orders; for ``wedge6`` this means the
VTK rule that triangle 0-1-2 has its right-hand normal pointing *away* from triangle 3-4-5).

Public API
----------
Model building (:mod:`workbench.fem.model`)
    ``FEModel(mesh, material, density=1040.0, rayleigh=(40.0, 0.03), formulation="mean_dilatation",
    gravity=(0, 0, 0))``
        ``material``: one material or a sequence with one per element (global element order).
        Materials: ``MooneyRivlin(c10=1037, c01=0, c11=0, c20=486, c02=0, kappa=None (-> 100 c10),
        bulk="quadratic"|"log", stiffening=9.0)`` and ``NeoHookean(shear_modulus, bulk_modulus)``
        (:mod:`workbench.fem.materials`; also via the registry ``material_models``: ``mooney_rivlin``,
        ``neo_hookean``). ``density``: scalar or (m,) kg/m^3. ``rayleigh``: (alpha 1/s, beta s).
        ``formulation``: ``"mean_dilatation"`` (one volume ratio per element, does not lock) or
        ``"displacement"`` (bulk term at every quadrature point; locks, for comparison only).
    ``model.fix_nodes(nodes, components="xyz", positions=None)`` fixes node dofs (optionally moved to
        ``positions`` (k, 3) m, e.g. for prescribed stretch).
    ``model.add_rigid_body(RigidBody.from_surface(name, vertices (n,3) m, faces (m,3), density=2000.0,
        dynamic=True)) -> RigidBody`` (or ``RigidBody(name, mass, inertia, position, ..., damping=(lin,
        ang))``; frame origin = centre of mass; body dofs: COM velocity and world angular velocity);
        ``model.attach_nodes(nodes, body_name)`` (FE nodes move with the body; eliminated through the
        attachment Jacobian).
    ``model.add_bundle(name, elements (k,) int, directions (k,3) or (k,Q,3), fibre=BlemkerFibre(...),
        stiffening=True)``: continuum Blemker fibre stress, activation ``a`` of the bundle; elements of
        activated bundles stiffen (C10, C20 scaled by ``1 + 9 min(sum a, 1)``).
    ``model.add_fibre_muscle(name, fibres: list of node-index polylines, max_force N, law="constant"
        | PeckLaw(...), elements=None (stiffened elements), segment_weights=None)``: point-to-point
        forces along mesh node polylines, force per segment ``a * max_force * w`` (default w = 1/fibres).
    ``model.add_axial_muscle(name, origin: Point, insertion: Point, law=PeckLaw(max_force, lopt,
        lmax, tendon_ratio, passive_fraction=0.015, damping=0.0) | LinearSpring(stiffness, rest_length,
        damping))``; points are ``NodePoint(i)``,
        ``model.body_point(body_name, world_xyz)``, ``FixedPoint(xyz)`` or a marker.
    ``model.add_marker(xyz (3,) m, name=None) -> Marker`` (element + natural coordinates by a Newton
        inverse map; ``model.marker_positions()`` (nm, 3)).
    ``model.add_exciter(name, {actuator_name: weight})`` groups actuators under one control.
    Joints (:mod:`workbench.fem.constraints`): ``model.add_constraint(CurveConstraint(name, point,
        curve (k,3) m, axis (3,), unilateral=True))`` (TMJ: a body point kept on the allowed side of
        a polyline swept along ``axis``; one-sided, active-set), ``PointJoint(name, point)`` (spherical).
    ``model.nodal_forces`` (n, 3) N: dead loads on nodes (with ``gravity``, scaled during load steps).
    ``model.set_activations({name: a})`` with a in [0, 1] (actuators or exciters).
    ``model.control_names`` lists the controls (exciters, then actuators not in an exciter).
    ``model.state`` holds ``x`` (n,3) m, ``v`` (n,3) m/s, body poses/velocities, ``time`` s.
    ``model.evaluate(state, controls, need_tangent) -> ForceEvaluation`` (energy J, reduced forces
        (ndof,) N, stiffness K (ndof, ndof), mass M, P); ``model.marker_jacobian()`` (3 nm, ndof);
        ``model.displaced(state, du, h=1, set_velocity=False)``; ``model.reduced_velocity(state)``.

Solvers (:mod:`workbench.fem.solvers`); failures raise ``ConvergenceError`` and leave the state unchanged.
Linear systems are solved by sparse Cholesky (CHOLMOD: supernodal through ``cvxopt`` when installed, else
simplicial through ``cholespy``; SuperLU for a matrix that is not positive definite); one factorisation
is reused over steps / Newton iterations through preconditioned CG (``model.linear_solver(purpose)``,
:class:`workbench.fem.linear.ReusedFactorization`), and refreshed when CG needs more than 8 iterations.
    ``static_solve(model, activations=None, load_steps=1, tol=1e-8, max_iter=60) -> StaticResult``
        (trust-region Newton on the potential energy: exact tangent inside a Steihaug-Toint CG,
        preconditioned by the Cholesky factor of the tangent with its element matrices projected on the
        positive semi-definite cone; with joints a Newton line search; load stepping of activations and
        loads; result: ``iterations``, ``factorizations``, ``trials``, ``cg_iterations``, ``residual``;
        the model state is updated).
    ``step(model, h=0.01, activations=None, tangent_interval=1)``: one constrained linearly implicit
        backward-Euler step (``tangent_interval`` > 1 reuses the factorised step matrix for that many
        steps: about 2.5x faster per step, larger time-discretisation error in fast transients).
    ``implicit_step(model, h=0.01, activations=None, newton=False, tol=1e-9)``: one fully implicit
        backward-Euler step by chord iterations on a kept, factorised step matrix (refactorised when they
        slow down; ``newton=True`` at every iterate); ``implicit_step_stats(model)`` counts them.
    ``forward_simulate(model, activations, duration, h=0.01, record_every=1, tangent_interval=1,
        method="linearised" | "implicit" | "newton") -> Trajectory`` with ``times`` (T,),
        ``nodes`` (T,n,3) m, ``body_positions`` (T,nb,3), ``body_rotations`` (T,nb,3,3),
        ``markers`` (T,nm,3), ``activations`` (T,nc). ``activations``: name -> constant, callable(t),
        or ``(times, values)`` (piecewise linear).
    ``step_system(model, h=0.01, activations=None) -> StepSystem`` for the inverse solver: at the current
        state ``solve(rhs)`` (factorised ``A = M + h D + h^2 K``, K taken at ``activations``, default 0),
        ``rhs0`` (rhs with all controls 0),
        ``unit_forces`` (ndof, nc): ``f(e_j) - f(0)`` per control, ``marker_jacobian`` (3 nm, ndof) so
        that marker velocities = ``J u`` for reduced velocities ``u``; ``velocities(a)`` = next reduced
        velocities for the control vector a (ordered as ``control_names``).

Quality (:mod:`workbench.fem.quality`), any length unit
    ``quadrature_jacobians(mesh)``, ``corner_jacobians(mesh) -> list per element type (m,k)``,
    ``jacobian_ratio(mesh) -> (m,)`` (min / max corner Jacobian, 0..1; <= 0 for an invalid element),
    ``tet_aspect_ratio(mesh) -> (m_tet,)`` (1 for the regular tetrahedron).

Example
-------
>>> import numpy as np
>>> from workbench.fem import FEModel, MooneyRivlin, static_solve, structured_hex_mesh
>>> mesh = structured_hex_mesh((0.02, 0.02, 0.02), (4, 4, 4))          # metres
>>> model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0)
>>> model.fix_nodes(np.flatnonzero(mesh.nodes[:, 2] < 1e-9))
>>> _ = model.add_bundle("B", np.arange(mesh.n_elements), np.tile([1.0, 0, 0], (mesh.n_elements, 1)))
>>> res = static_solve(model, {"B": 0.1})
>>> moved = model.state.x                                             # (n, 3) m
"""

from workbench.fem.actuators import BlemkerFibre, LinearSpring, PeckLaw
from workbench.fem.constraints import CurveConstraint, PointJoint
from workbench.fem.materials import MooneyRivlin, NeoHookean
from workbench.fem.mesh import Mesh
from workbench.fem.model import FEModel, State
from workbench.fem.points import BodyPoint, FixedPoint, Marker, NodePoint
from workbench.fem.rigid import RigidBody
from workbench.fem.solvers import (
    StaticResult,
    StepSystem,
    Trajectory,
    forward_simulate,
    implicit_step,
    static_solve,
    step,
    step_system,
)
from workbench.fem.structured import structured_hex_mesh

__all__ = [
    "BlemkerFibre", "BodyPoint", "LinearSpring", "CurveConstraint", "FEModel", "FixedPoint", "Marker", "Mesh",
    "MooneyRivlin", "NeoHookean", "NodePoint", "PeckLaw", "PointJoint", "RigidBody", "State",
    "StaticResult", "StepSystem", "Trajectory", "forward_simulate", "implicit_step", "static_solve", "step",
    "step_system", "structured_hex_mesh",
]
