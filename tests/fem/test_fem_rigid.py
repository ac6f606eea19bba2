"""Rigid bodies: mass properties, free fall, a damped spring, a pendulum on a spherical joint, the TMJ
one-sided curve constraint and FE nodes attached to a body."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.fem import (
    CurveConstraint,
    FEModel,
    FixedPoint,
    LinearSpring,
    Mesh,
    MooneyRivlin,
    PointJoint,
    RigidBody,
    forward_simulate,
    static_solve,
    step,
    structured_hex_mesh,
)
from workbench.fem.rigid import mass_properties


def test_mass_properties_of_box_and_sphere() -> None:
    box = trimesh.creation.box(extents=(0.02, 0.03, 0.04))
    m, com, inertia = mass_properties(box.vertices + [1.0, 2.0, 3.0], box.faces, 2000.0)
    assert m == pytest.approx(2000.0 * 0.02 * 0.03 * 0.04)
    np.testing.assert_allclose(com, [1.0, 2.0, 3.0], atol=1e-12)
    expect = m / 12.0 * np.diag([0.03**2 + 0.04**2, 0.02**2 + 0.04**2, 0.02**2 + 0.03**2])
    np.testing.assert_allclose(inertia, expect, rtol=1e-10, atol=1e-16)
    sph = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    m, com, inertia = mass_properties(sph.vertices, sph.faces, 1000.0)
    v = float(sph.volume)
    assert m == pytest.approx(1000.0 * v, rel=1e-10)
    np.testing.assert_allclose(inertia, 0.4 * m * 0.05**2 * np.eye(3), rtol=5e-3, atol=1e-12)


def body_only_model(**body_kw: object) -> FEModel:
    """A model whose FE part is one fixed tetrahedron, so only the bodies move."""
    tet = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]) * 0.01 + [5.0, 5.0, 5.0], {"tet4": np.array([[0, 1, 2, 3]])})
    model = FEModel(tet, MooneyRivlin(), gravity=body_kw.pop("gravity", (0.0, 0.0, 0.0)))  # type: ignore[arg-type]
    model.fix_nodes(range(4))
    return model


def test_free_fall_matches_closed_form() -> None:
    model = body_only_model(gravity=(0.0, 0.0, -9.81))
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    model.add_rigid_body(RigidBody.from_surface("b", box.vertices, box.faces, 2000.0))
    h, n = 0.002, 100
    traj = forward_simulate(model, {}, n * h, h=h)
    t = traj.times
    z = traj.body_positions[:, 0, 2]
    np.testing.assert_allclose(z, -0.5 * 9.81 * t * (t + h), atol=1e-12)  # backward Euler, exactly
    assert z[-1] == pytest.approx(-0.5 * 9.81 * t[-1] ** 2, rel=0.02)  # the continuous solution


def spring_run(h: float, k: float, zeta: float, periods: float,
               method: str = "linearised") -> tuple[np.ndarray, np.ndarray, float, float]:
    model = body_only_model()
    box = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    body = model.add_rigid_body(RigidBody.from_surface("b", box.vertices + [0.1, 0.0, 0.0], box.faces, 1000.0))
    m = body.mass
    w0 = np.sqrt(k / m)
    d = 2 * zeta * np.sqrt(k * m)
    model.add_axial_muscle("s", FixedPoint((0.0, 0.0, 0.0)), model.body_point("b", (0.1, 0.0, 0.0)),
                           LinearSpring(k, 0.09, damping=d))
    T = 2 * np.pi / w0
    every = int(round(0.01 * T / h))
    traj = forward_simulate(model, {}, periods * T, h=h, record_every=every, method=method)
    return traj.times, traj.body_positions[:, 0, 0] - 0.09, w0, T


def test_damped_spring_matches_closed_form() -> None:
    """Backward Euler is first order: plain runs are within its damping error, and the Richardson
    extrapolation of two step sizes matches the closed-form damped oscillation closely."""
    k, zeta = 0.4, 0.1
    t1, x1, w0, T = spring_run(T_STEP := 2 * np.pi / 20.0 / 200, k, zeta, 1.0)
    t2, x2, _, _ = spring_run(T_STEP / 2, k, zeta, 1.0)
    wd = w0 * np.sqrt(1 - zeta**2)
    exact = 0.01 * np.exp(-zeta * w0 * t1) * (np.cos(wd * t1) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t1))
    np.testing.assert_allclose(t1, t2)
    assert np.abs(x1 - exact).max() < 0.12 * 0.01  # backward Euler loses ~(w h)^2 / 2 per step
    rich = 2 * x2 - x1
    assert np.abs(rich - exact).max() < 0.005 * 0.01
    assert np.abs(x2 - exact).max() < 0.6 * np.abs(x1 - exact).max()  # first-order convergence


def test_pendulum_on_point_joint_has_small_amplitude_period() -> None:
    model = body_only_model(gravity=(0.0, 0.0, -9.81))
    rod = trimesh.creation.box(extents=(0.01, 0.01, 0.2))
    model.add_rigid_body(RigidBody.from_surface("p", rod.vertices + [0.0, 0.0, -0.1], rod.faces, 1000.0))
    pivot = model.body_point("p", (0.0, 0.0, 0.0))
    model.add_constraint(PointJoint("pivot", pivot))
    # small initial angular velocity about x
    model.state.body_v[0] = [0.0, 0.0, 0.0, 0.05, 0.0, 0.0]
    model.state.body_v[0, :3] = np.cross(model.state.body_v[0, 3:], model.state.body_p[0] - 0.0)
    b = model.bodies[0]
    Ip = b.inertia[0, 0] + b.mass * 0.1**2
    period = 2 * np.pi * np.sqrt(Ip / (b.mass * 9.81 * 0.1))
    h = 1e-3
    traj = forward_simulate(model, {}, 2.2 * period, h=h)
    y = traj.body_positions[:, 0, 1]
    # zero crossings from + to - and - to + give half periods
    s = np.sign(y[1:])
    cross = np.flatnonzero(s[1:] != s[:-1]) + 1
    tc = traj.times[1:][cross]
    half = np.diff(tc)
    assert len(half) >= 2
    assert 2 * half.mean() == pytest.approx(period, rel=0.01)
    # the joint holds: pivot stays at the origin
    R = traj.body_rotations[-1, 0]
    piv = traj.body_positions[-1, 0] + R @ np.asarray(pivot.local)
    assert np.linalg.norm(piv) < 1e-4


def test_tmj_curve_constraint_is_one_sided() -> None:
    """A falling body lands on a curved surface and slides on it without sinking in; pulled upwards it
    leaves the surface (a one-sided constraint)."""
    model = body_only_model(gravity=(0.0, 0.0, -9.81))
    box = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    model.add_rigid_body(RigidBody.from_surface("jaw", box.vertices + [0.0, 0.004, 0.01], box.faces, 2000.0))
    s = np.linspace(-0.03, 0.03, 61)
    curve = np.column_stack([np.zeros_like(s), s, -0.004 + 5.0 * s**2])  # sagittal (y-z) profile
    condyle = model.body_point("jaw", (0.0, 0.004, 0.01))  # at the centre of mass
    # tangent along +y, axis +x: the allowed side is x cross y = +z (above the eminence)
    tmj = CurveConstraint("tmj", condyle, curve, axis=np.array([1.0, 0.0, 0.0]))
    model.add_constraint(tmj)
    gaps, ys = [], []
    for _ in range(200):
        step(model, 0.005)
        gaps.append(float(tmj.evaluate(model, model.state)[1][0]))
        ys.append(float(model.state.body_p[0, 1]))
    g = np.array(gaps)
    assert g[:5].min() > 0.005  # free fall before contact: not glued to the surface
    assert g.min() > -3e-4  # it does not sink through (up to the step's linearisation)
    assert np.abs(g[100:]).max() < 1e-4  # in contact once landed
    # it slides along the frictionless bowl to the other side
    assert min(ys) < -0.002
    assert max(abs(y) for y in ys) < 0.005  # start plus what the tangential landing speed carries
    model.gravity = np.array([0.0, 0.0, 9.81])  # now pulled upwards: the constraint releases
    for _ in range(20):
        step(model, 0.005)
    assert float(tmj.evaluate(model, model.state)[1][0]) > 0.01


def test_fe_block_hanging_from_attached_body() -> None:
    """A soft block attached to a body that hangs on a spring: static equilibrium balances gravity."""
    mesh = structured_hex_mesh((0.02, 0.02, 0.02), (2, 2, 2), origin=(-0.01, -0.01, -0.02))
    model = FEModel(mesh, MooneyRivlin(c10=5000.0, c20=0.0), density=1000.0, gravity=(0.0, 0.0, -9.81))
    plate = trimesh.creation.box(extents=(0.02, 0.02, 0.004))
    body = model.add_rigid_body(RigidBody.from_surface("plate", plate.vertices + [0, 0, 0.002], plate.faces, 1000.0))
    top = np.flatnonzero(mesh.nodes[:, 2] > -1e-12)
    model.attach_nodes(top, "plate")
    k = 50.0
    model.add_axial_muscle("spring", FixedPoint((0.0, 0.0, 0.1)), model.body_point("plate", (0.0, 0.0, 0.004)),
                           LinearSpring(k, 0.05))
    result = static_solve(model, load_steps=2)
    total = body.mass + model.node_mass[np.setdiff1d(np.arange(mesh.n_nodes), top)].sum() + model.node_mass[top].sum()
    p = model.point_position(model.body_point("plate", model.state.body_p[0] + [0, 0, 0.002]), model.state)
    length = 0.1 - (model.state.body_p[0, 2] + 0.002)
    assert k * (length - 0.05) == pytest.approx(total * 9.81, rel=1e-6)
    # the body does not tilt (symmetric load; rotation about the spring axis is free) and the block hangs.
    # The solver guarantees |f| <= tol |f0| for the reduced force f; to first order the configuration then
    # lies within |f| / lambda of the exact (untilted) equilibrium, lambda the smallest non-zero eigenvalue
    # of the tangent there (the free rotation about the spring axis has none and does not move R[:, 2]).
    assert result.residual <= 1e-8 * result.reference_force
    K = model.evaluate(model.state, {}, True).K
    assert K is not None
    lam = np.linalg.eigvalsh(K.toarray())
    lam_min = lam[lam > 1e-9 * np.abs(lam).max()].min()
    tilt_bound = 2.0 * result.residual / lam_min
    np.testing.assert_allclose(model.state.body_R[0][:, 2], [0.0, 0.0, 1.0], atol=tilt_bound + 1e-15)
    assert model.state.x[:, 2].min() < p[2] - 0.02
    _ = step
