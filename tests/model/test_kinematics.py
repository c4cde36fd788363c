"""Forward kinematics against the paper's eqs. 16-17 written out literally, J_e, and IK."""

import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from mmr_model import (
    OutOfReachError,
    ee_jacobian,
    ee_pose,
    ee_positions,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_many,
)

PHI_KNOWN = np.array([math.pi / 2, -0.222635, 1.63105, 0.162383, 0.0])


def eq17_literal(d, q):
    """eq. 17 exactly as printed, Table A1's symbols (youBot, n_m = 5)."""
    b, a = d.base, d.arm
    x, y, th, p1, p2, p3, p4, _ = q
    L2, L3, L4, L5 = a[1].L, a[2].L, a[3].L, a[4].L
    r = a[0].r_b + L2 * math.sin(p2) + L3 * math.sin(p2 + p3) + (L4 + L5) * math.sin(p2 + p3 + p4)
    return np.array(
        [
            x + b.L_x * math.cos(th) + r * math.cos(p1 - th),
            y + b.L_x * math.sin(th) - r * math.sin(p1 - th),
            b.h_b + b.h_c + a[0].L + d.fixed_link.L_b + L2 * math.cos(p2) + L3 * math.cos(p2 + p3)
            + (L4 + L5) * math.cos(p2 + p3 + p4),
        ]
    )


def eq16_literal(q):
    """eq. 16 exactly as printed."""
    _, _, th, p1, p2, p3, p4, p5 = q
    a1, a2 = math.cos(p2 + p3 + p4), math.sin(p2 + p3 + p4)
    c, s = math.cos(p1 - th), math.sin(p1 - th)
    c5, s5 = math.cos(p5), math.sin(p5)
    return np.array(
        [
            [s * s5 - c * a1 * c5, s * c5 + a1 * c * s5, -a2 * c],
            [c * s5 + a1 * s * c5, c * c5 - a1 * s * s5, a2 * s],
            [a2 * c5, -a2 * s5, -a1],
        ]
    )


def test_known_answer(youbot):
    Lx = youbot.desc.base.L_x
    q = np.array([4.0, 2.0 - Lx, math.pi / 2, *PHI_KNOWN])
    X = ee_pose(youbot.kin, q)
    # The paper's angles have 6 digits, so its (4.35, 2, 0.46) holds to about 1e-6 m.
    np.testing.assert_allclose(X[:3], [4.35, 2.0, 0.46], atol=2e-6)
    assert X[3] == pytest.approx(math.pi / 2, abs=1e-5)
    assert X[4] == pytest.approx(0.0, abs=1e-12)


def test_fk_equals_eqs_16_17_at_random_q(youbot):
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(-4, 4, 8)
        p, R = forward_kinematics(youbot.kin, q)
        np.testing.assert_allclose(p, eq17_literal(youbot.desc, q), atol=1e-12)
        np.testing.assert_allclose(R, eq16_literal(q), atol=1e-12)
        np.testing.assert_allclose(ee_pose(youbot.kin, q)[:3], p, atol=1e-12)


def test_ee_positions_of_many_rows_equal_ee_pose_row_by_row(any_model):
    rng = np.random.default_rng(11)
    q = rng.uniform(-4, 4, (300, any_model.n))
    rows = np.array([ee_pose(any_model.kin, qk)[:3] for qk in q])
    np.testing.assert_allclose(ee_positions(any_model.kin, q), rows, rtol=0, atol=1e-14)


def test_jacobian_matches_finite_differences(any_model):
    rng = np.random.default_rng(3)
    n = any_model.n
    for _ in range(20):
        q = rng.uniform(-3, 3, n)
        J = ee_jacobian(any_model.kin, q)
        h = 1e-6
        Jn = np.column_stack(
            [(ee_pose(any_model.kin, q + h * e) - ee_pose(any_model.kin, q - h * e)) / (2 * h) for e in np.eye(n)]
        )
        np.testing.assert_allclose(J, Jn, atol=1e-8)


def test_ik_known_answer(youbot):
    Lx = youbot.desc.base.L_x
    phi = inverse_kinematics(youbot.kin, np.array([4.35, 2.0, 0.46, math.pi / 2, 0.0]), (4.0, 2.0 - Lx), math.pi / 2)
    np.testing.assert_allclose(phi, PHI_KNOWN, atol=1e-5)


def test_ik_agrees_with_a_numerical_solve_of_eq_17(youbot):
    """Closed form vs scipy's fsolve on eqs. 17 and 19 (an independent route)."""
    d = youbot.desc
    base, th = (0.1, 0.2), 0.9
    # A reachable pose: the arm's plane at zeta = 0.3, reach 0.3 m, height 0.38 m, psi = 1.1.
    zeta = 0.3
    arm_base = np.array(base) + d.base.L_x * np.array([math.cos(th), math.sin(th)])
    xy = arm_base + 0.3 * np.array([math.cos(zeta), math.sin(zeta)])
    pose = np.array([xy[0], xy[1], 0.38, 1.1, zeta])
    phi = inverse_kinematics(youbot.kin, pose, base, th)

    def residual(p234):
        q = np.array([base[0], base[1], th, th - pose[4], *p234, 0.0])
        return [*(eq17_literal(d, q)[[0, 2]] - pose[[0, 2]]), sum(p234) - pose[3]]

    sol = fsolve(residual, phi[1:4] + 0.05, xtol=1e-13)
    np.testing.assert_allclose(sol, phi[1:4], atol=1e-9)


def test_ik_round_trip_random_poses(any_model):
    rng = np.random.default_rng(11)
    kin = any_model.kin
    for _ in range(200):
        q = rng.uniform(-1.2, 1.2, any_model.n)
        q[3 + kin.pitch_joints[1]] = rng.uniform(0.2, 2.0)  # elbow up, away from the stretched singularity
        if kin.roll_joint is not None:
            q[3 + kin.roll_joint] = 0.3
        X = ee_pose(kin, q)
        phi = inverse_kinematics(kin, X, q[:2], q[2], phi_roll=0.3, previous=q[3:])
        np.testing.assert_allclose(phi, q[3:], atol=1e-9)


def test_ik_is_continuous_along_a_path_through_zero_elbow(youbot):
    """With `previous`, the branch follows the motion even where the elbow crosses zero."""
    kin = youbot.kin
    prev = None
    path = []
    for t in np.linspace(0.0, 1.0, 200):
        q = np.array([0.0, 0.0, 0.3, 0.2 + t, -0.4 + 0.8 * t, 0.6 - 1.2 * t, 0.9, 0.0])
        phi = inverse_kinematics(kin, ee_pose(kin, q), q[:2], q[2], previous=prev if prev is not None else q[3:])
        path.append(phi)
        prev = phi
    steps = np.abs(np.diff(np.array(path), axis=0)).max()
    assert steps < 0.02


def test_ik_out_of_reach(youbot):
    with pytest.raises(OutOfReachError, match="reaches"):
        inverse_kinematics(youbot.kin, np.array([2.0, 0.0, 0.46, math.pi / 2, 0.0]), (0.0, 0.0), 0.0)
    with pytest.raises(OutOfReachError, match="off the arm's plane"):
        inverse_kinematics(youbot.kin, np.array([0.4, 0.2, 0.46, math.pi / 2, 0.0]), (0.0, 0.0), 0.0)


def test_wheel_split_round_trip_is_exact():
    from mmr_model import combine_wheel_torques, split_wheel_torques

    rng = np.random.default_rng(12)
    for tau_d, tau_i in rng.normal(0, 7, (1000, 2)):
        w = split_wheel_torques(tau_d, tau_i)
        assert w[0] == w[2] == -tau_i / 2 and w[1] == w[3] == tau_d / 2  # eq. 47, Fig. 11's signs
        assert combine_wheel_torques(w) == (tau_d, tau_i)


@pytest.mark.parametrize("elbow", [1, -1])
def test_ik_of_many_rows_equals_ik_row_by_row(any_model, elbow):
    """The batch solve (a whole trajectory's references at once) against the scalar IK, both branches."""
    rng = np.random.default_rng(12)
    kin = any_model.kin
    q = rng.uniform(-3.0, 3.0, (300, any_model.n))
    q[:, 3 + kin.pitch_joints[1]] = elbow * rng.uniform(0.05, 2.5, 300)
    X = np.array([ee_pose(kin, row) for row in q])
    many = inverse_kinematics_many(kin, X, q[:, :2], q[:, 2], phi_roll=0.3, elbow=elbow)
    one = np.array([inverse_kinematics(kin, x, row[:2], row[2], phi_roll=0.3, elbow=elbow)
                    for x, row in zip(X, q, strict=True)])
    np.testing.assert_allclose(many, one, rtol=0, atol=1e-12)
    back = np.array([ee_pose(kin, np.r_[row[:3], p]) for row, p in zip(q, many, strict=True)])
    np.testing.assert_allclose(back, X, atol=1e-9)


def test_ik_of_many_rows_refuses_the_first_bad_row_as_the_scalar_ik_does(youbot):
    good = ee_pose(youbot.kin, np.r_[0.0, 0.0, 0.0, PHI_KNOWN])
    far = np.array([2.0, 0.0, 0.46, math.pi / 2, 0.0])
    off = np.array([0.4, 0.2, 0.46, math.pi / 2, 0.0])
    zeros = np.zeros((3, 2))
    with pytest.raises(OutOfReachError, match="reaches"):
        inverse_kinematics_many(youbot.kin, np.array([good, far, off]), zeros, np.zeros(3))
    with pytest.raises(OutOfReachError, match="off the arm's plane"):
        inverse_kinematics_many(youbot.kin, np.array([good, off, far]), zeros, np.zeros(3))
