"""Each force term of the FE model on its own: energy against force and force against stiffness by central
finite differences in the reduced coordinates, and ``FEModel.evaluate`` as the sum of the terms."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from workbench.fem import (
    BlemkerFibre,
    BodyPoint,
    FEModel,
    FixedPoint,
    LinearSpring,
    MooneyRivlin,
    NodePoint,
    PeckLaw,
    RigidBody,
    State,
    structured_hex_mesh,
)
from workbench.fem.terms import (
    DEFAULT_TERMS,
    Attachments,
    AxialMuscles,
    Continuum,
    FibreMuscles,
    ForceTerm,
    NodalLoads,
    RigidBodies,
    TermContext,
)

SIZE = 0.01  # m, element edge
CONTROLS = {"B": 0.6, "F": 0.7, "C": 0.4, "A": 0.5, "S": 0.0}


def ctl(model: FEModel) -> dict[str, float]:
    """The activations of CONTROLS that the model has actuators for."""
    return {k: v for k, v in CONTROLS.items() if k in model.actuator_names}


def box_inertia(mass: float, a: float) -> np.ndarray:
    return mass * a * a / 6.0 * np.diag([1.0, 1.3, 0.8])


def two_hexes(gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> FEModel:
    """Two 10 mm hexahedra side by side (12 nodes), one with an activated Blemker bundle."""
    mesh = structured_hex_mesh((2 * SIZE, SIZE, SIZE), (2, 1, 1))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0, gravity=gravity)
    model.add_bundle("B", [0], np.array([[1.0, 0.2, 0.1]]), BlemkerFibre(sigma_max=1e5))
    return model


def with_muscles(model: FEModel) -> FEModel:
    model.add_fibre_muscle("F", [[0, 7], [1, 8, 4]], max_force=2.0, law=PeckLaw(2.0, 0.012, 0.02, 0.1, 0.05),
                           elements=[0])
    model.add_fibre_muscle("C", [[3, 11]], max_force=1.0)
    return model


def hanging_block() -> FEModel:
    """Two hexahedra whose top nodes are attached to a free plate, plus a spring and nodal loads."""
    mesh = structured_hex_mesh((2 * SIZE, SIZE, SIZE), (2, 1, 1), origin=(-SIZE, -0.5 * SIZE, -SIZE))
    model = FEModel(mesh, MooneyRivlin(c10=5000.0, c20=300.0), density=1000.0, gravity=(0.0, 0.0, -9.81))
    model.add_rigid_body(RigidBody("plate", 0.01, box_inertia(0.01, 0.02), np.array([0.0, 0.0, 0.002])))
    model.attach_nodes(np.flatnonzero(mesh.nodes[:, 2] > -1e-12), "plate")
    model.nodal_forces[0] = [0.2, -0.1, 0.05]
    model.add_axial_muscle("S", FixedPoint((0.0, 0.0, 0.1)), model.body_point("plate", (0.004, 0.0, 0.004)),
                           LinearSpring(50.0, 0.05))
    return model


def perturbed(model: FEModel, seed: int, spread: float = 0.05, rot: float = 0.05) -> State:
    """A state moved by random reduced coordinates (spread x SIZE on nodes and bodies, rot rad)."""
    rng = np.random.default_rng(seed)
    du = rng.normal(0, spread * SIZE, model.ndof)
    for o in model.layout()[1]:
        if o >= 0:
            du[o + 3:o + 6] = rng.normal(0, rot, 3)
    return model.displaced(model.state, du)


def steps(model: FEModel) -> np.ndarray:
    """Finite-difference step per reduced dof: 1e-7 SIZE on positions, 1e-6 rad on rotations."""
    h = np.full(model.ndof, 1e-7 * SIZE)
    for o in model.layout()[1]:
        if o >= 0:
            h[o + 3:o + 6] = 1e-6
    return h


def differences(model: FEModel, s: State, terms: Sequence[ForceTerm]) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of the energy (gradient (ndof,)) and of the force (Hessian (ndof, ndof))."""
    h = steps(model)
    g = np.zeros(model.ndof)
    H = np.zeros((model.ndof, model.ndof))
    for i in range(model.ndof):
        d = np.zeros(model.ndof)
        d[i] = h[i]
        ep = model.evaluate(model.displaced(s, d), ctl(model), False, terms=terms)
        em = model.evaluate(model.displaced(s, -d), ctl(model), False, terms=terms)
        g[i] = (ep.energy - em.energy) / (2 * h[i])
        H[:, i] = -(ep.force - em.force) / (2 * h[i])
    return g, H


def stiffness(model: FEModel, s: State, terms: Sequence[ForceTerm]) -> tuple[np.ndarray, np.ndarray]:
    ev = model.evaluate(s, ctl(model), True, terms=terms)
    K = np.zeros((model.ndof, model.ndof)) if ev.K is None else ev.K.toarray()
    return ev.force, K


def close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-5) -> bool:
    return bool(np.linalg.norm(a - b) <= rtol * max(float(np.linalg.norm(b)), 1e-300))


def test_continuum_elements_and_bundle() -> None:
    model = two_hexes()
    model.fix_nodes([0], "xyz")
    s = perturbed(model, 1)
    f, K = stiffness(model, s, [Continuum()])
    g, H = differences(model, s, [Continuum()])
    assert np.linalg.norm(g) > 0 and close(-f, g) and close(K, H)
    ev = model.evaluate(s, ctl(model), True, terms=[Continuum()])
    assert ev.K_fe is not None and ev.elastic is not None
    assert np.array_equal(ev.K_fe.toarray(), K)
    assert np.isclose(ev.M_fe.diagonal().sum(), 3 * model.node_mass[1:].sum(), rtol=1e-14)


def test_nodal_loads_are_linear_in_the_positions() -> None:
    model = two_hexes()
    model.nodal_forces[5] = [0.3, 0.0, -0.2]
    s = perturbed(model, 2)
    f, K = stiffness(model, s, [NodalLoads()])
    g, H = differences(model, s, [NodalLoads()])
    assert close(-f, g, 1e-8)
    assert not K.any() and np.abs(H).max() < 1e-9 * np.abs(f).max()
    fext = model.nodal_forces + model.node_mass[:, None] * model.gravity
    assert np.allclose(f, fext.ravel(), rtol=1e-14, atol=0)
    half = model.evaluate(s, ctl(model), False, 0.5, terms=[NodalLoads()])
    assert np.allclose(half.force, 0.5 * f, rtol=1e-14, atol=0)


def test_fibre_muscles_along_node_polylines() -> None:
    model = with_muscles(two_hexes())
    s = perturbed(model, 3)
    f, K = stiffness(model, s, [FibreMuscles()])
    g, H = differences(model, s, [FibreMuscles()])
    assert np.linalg.norm(g) > 0 and close(-f, g) and close(K, H)


def test_rigid_bodies_gravity_and_inertia() -> None:
    model = two_hexes()
    body = model.add_rigid_body(RigidBody("b", 0.05, box_inertia(0.05, 0.03), np.array([0.1, 0.0, 0.0])))
    s = perturbed(model, 4, rot=0.3)
    f, K = stiffness(model, s, [RigidBodies()])
    g, H = differences(model, s, [RigidBodies()])
    o = model.layout()[1][0]
    assert close(-f, g, 1e-8) and np.allclose(f[o:o + 3], body.mass * model.gravity, rtol=1e-14, atol=0)
    assert not K.any() and not H.any()
    M = model.evaluate(s, ctl(model), False, terms=[RigidBodies()]).M.toarray()
    R = s.body_R[0]
    np.testing.assert_allclose(M[o:o + 3, o:o + 3], body.mass * np.eye(3), rtol=1e-14)
    np.testing.assert_allclose(M[o + 3:o + 6, o + 3:o + 6], R @ body.inertia @ R.T, rtol=1e-14)
    assert not M[:o].any()


def test_attachments_complete_the_stiffness_of_node_forces_on_a_rotating_body() -> None:
    """Node forces on nodes attached to a body: the reduced stiffness of the node terms alone misses the
    rotation of the attached offsets; with the Attachments term it matches the symmetric part of the
    differences (the antisymmetric part is the torque of the node forces, zero at equilibrium)."""
    model = hanging_block()
    s = perturbed(model, 5, rot=0.1)
    node_terms: list[ForceTerm] = [Continuum(), NodalLoads()]
    g, H = differences(model, s, node_terms)
    sym = 0.5 * (H + H.T)
    f, K = stiffness(model, s, [*node_terms, Attachments()])
    _, K_nodes = stiffness(model, s, node_terms)
    assert close(-f, g) and close(K, sym)
    o = model.layout()[1][0]
    rot = slice(o + 3, o + 6)
    assert close(K[rot, rot], sym[rot, rot]) and not close(K_nodes[rot, rot], sym[rot, rot], 0.1)
    np.testing.assert_array_equal((K - K_nodes)[:o], 0.0)
    assert np.abs((K - K_nodes)[rot, rot]).max() > 0
    ctx = TermContext(model, s, model.actuator_activations(ctl(model)))
    # no node forces summed before it: nothing to add
    assert not Attachments().evaluate(ctx).blocks.matrix(model.ndof).toarray().any()
    ctx.need_tangent = False
    assert not Attachments().evaluate(ctx).blocks


def test_axial_muscles_between_points() -> None:
    model = two_hexes()
    model.add_axial_muscle("A", FixedPoint((0.04, 0.0, 0.0)), NodePoint(2), PeckLaw(5.0, 0.012, 0.02, 0.2))
    marker = model.add_marker((0.5 * SIZE, 0.4 * SIZE, 0.6 * SIZE))
    model.add_axial_muscle("S", marker, NodePoint(10), LinearSpring(30.0, 0.005))
    s = perturbed(model, 6)
    f, K = stiffness(model, s, [AxialMuscles()])
    g, H = differences(model, s, [AxialMuscles()])
    assert np.linalg.norm(g) > 0 and close(-f, g) and close(K, H)


def test_axial_muscle_on_a_body_point() -> None:
    """On a body point the stiffness leaves out the second derivative of the point's rotating offset:
    exact in the translations, and the forces exact in all six dofs."""
    model = two_hexes()
    model.add_rigid_body(RigidBody("b", 0.05, box_inertia(0.05, 0.03), np.array([0.1, 0.0, 0.0])))
    model.add_axial_muscle("A", NodePoint(2), BodyPoint("b", (0.01, 0.005, 0.0)), PeckLaw(5.0, 0.08, 0.12, 0.2))
    s = perturbed(model, 7, rot=0.2)
    f, K = stiffness(model, s, [AxialMuscles()])
    g, H = differences(model, s, [AxialMuscles()])
    assert close(-f, g)
    o = model.layout()[1][0]
    keep = np.r_[0:o + 3]
    assert close(K[np.ix_(keep, keep)], H[np.ix_(keep, keep)])


@pytest.mark.parametrize("psd", [False, True])
def test_evaluate_is_the_sum_of_the_terms(psd: bool) -> None:
    model = with_muscles(hanging_block())
    model.add_bundle("B", [1], np.array([[0.0, 1.0, 0.3]]))
    s = perturbed(model, 8, rot=0.1)
    ev = model.evaluate(s, ctl(model), True, 0.7, psd=psd)
    assert model.terms == DEFAULT_TERMS
    ctx = TermContext(model, s, model.actuator_activations(ctl(model)), 0.7, True, None, psd)
    energy, force, K = 0.0, np.zeros(model.ndof), np.zeros((model.ndof, model.ndof))
    for term in DEFAULT_TERMS:
        part = term.evaluate(ctx)
        if part.node_gradient is not None:
            ctx.node_gradient += part.node_gradient
        energy += part.energy
        force += part.reduced_force(ctx)
        K += part.reduced_stiffness(model.ndof).toarray()
    assert ev.K is not None
    assert ev.energy == pytest.approx(energy, rel=1e-13)
    np.testing.assert_allclose(ev.force, force, rtol=0, atol=1e-13 * np.abs(force).max())
    np.testing.assert_allclose(ev.K.toarray(), K, rtol=0, atol=1e-13 * np.abs(K).max())
    assert (ev.K_psd is not None) == psd
    g, _ = differences(model, s, DEFAULT_TERMS)
    assert close(-model.evaluate(s, ctl(model), False).force, g)


def test_axial_muscles_between_bodies_at_once_as_one_by_one() -> None:
    """Peck muscles between body points and fixed points are evaluated all at once: the energy, forces
    and stiffness of the loop over the muscles (to round-off), and the forces the finite differences of
    the energy."""
    import workbench.fem.terms as terms

    model = two_hexes()
    model.add_rigid_body(RigidBody("b", 0.05, box_inertia(0.05, 0.03), np.array([0.1, 0.0, 0.0])))
    model.add_rigid_body(RigidBody("c", 0.04, box_inertia(0.04, 0.02), np.array([0.0, 0.1, 0.02])))
    model.add_rigid_body(RigidBody("fixed", 0.04, box_inertia(0.04, 0.02), np.array([0.0, -0.1, 0.0]),
                                   dynamic=False))
    model.add_axial_muscle("A", BodyPoint("b", (0.01, 0.005, 0.0)), BodyPoint("c", (0.0, -0.01, 0.003)),
                           PeckLaw(5.0, 0.12, 0.2, 0.2))
    model.add_axial_muscle("S", FixedPoint((0.05, 0.05, 0.1)), BodyPoint("c", (0.002, 0.0, 0.004)),
                           PeckLaw(3.0, 0.06, 0.1, 0.1, 0.05))
    model.add_axial_muscle("P", BodyPoint("fixed", (0.0, 0.01, 0.0)), BodyPoint("b", (0.0, 0.0, 0.01)),
                           PeckLaw(2.0, 0.15, 0.3))
    model.add_axial_muscle("Q", BodyPoint("b", (0.0, 0.01, 0.0)), BodyPoint("b", (0.01, 0.0, -0.01)),
                           PeckLaw(2.0, 0.01, 0.03))
    s = perturbed(model, 8, rot=0.2)
    act = {"A": 0.5, "S": 0.3, "P": 0.8, "Q": 0.2}
    assert terms._axial_plan(model) is not None
    ev = model.evaluate(s, act, True, terms=[AxialMuscles()])
    saved = terms._axial_plan
    terms._axial_plan = lambda model: None  # type: ignore[assignment]
    try:
        ref = model.evaluate(s, act, True, terms=[AxialMuscles()])
    finally:
        terms._axial_plan = saved
    assert ev.K is not None and ref.K is not None
    np.testing.assert_allclose(ev.energy, ref.energy, rtol=1e-13)
    np.testing.assert_allclose(ev.force, ref.force, rtol=1e-12, atol=1e-13 * np.abs(ref.force).max())
    np.testing.assert_allclose(ev.K.toarray(), ref.K.toarray(), rtol=1e-12, atol=1e-13 * np.abs(ref.K).max())
    h = steps(model)
    g = np.zeros(model.ndof)
    for i in model.layout()[1][:2].tolist():
        for j in range(i, i + 6):
            d = np.zeros(model.ndof)
            d[j] = h[j]
            ep = model.evaluate(model.displaced(s, d), act, False, terms=[AxialMuscles()]).energy
            em = model.evaluate(model.displaced(s, -d), act, False, terms=[AxialMuscles()]).energy
            g[j] = (ep - em) / (2 * h[j])
    assert np.abs(g).max() > 0 and close(-ev.force, g)


def test_reduced_mass_of_attached_nodes_against_the_sparse_product() -> None:
    """The FE nodes' reduced mass summed per body equals ``P^T M P`` by sparse products (pattern and
    values to round-off), and its translation block is the attached nodes' total mass."""
    model = hanging_block()
    s = perturbed(model, 9, rot=0.3)
    P = model.velocity_map(s)
    fast, ref = model._fe_mass(P, False, s), model._fe_mass(P, False)
    assert np.array_equal(fast.indptr, ref.indptr) and np.array_equal(fast.indices, ref.indices)
    np.testing.assert_allclose(fast.data, ref.data, rtol=1e-13, atol=1e-16)
    o = model.layout()[1][0]
    np.testing.assert_allclose(fast.toarray()[o:o + 3, o:o + 3],
                               model.node_mass[model._attached == 0].sum() * np.eye(3), rtol=1e-13)
