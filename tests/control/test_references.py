"""References: the soft polynomial, eqs. 23-24 and 49 for the base, IK-driven arm references."""

import math

import numpy as np
import pytest

from mmr_model import ee_jacobian, ee_pose
from mmr_server.control.references import (
    BaseDerivatives,
    CircleSegment,
    _ArmIK,
    base_reference,
    heading_eq49,
    soft_step,
)
from mmr_server.plan import _trajectory
from mmr_server.scenario import BoxMasterReference, CircleReference


def p1_eq51(t):
    """eq. 51's p_1(t) exactly as printed."""
    return -5 * t**7 / 524288 + 35 * t**6 / 131072 - 21 * t**5 / 8192 + 35 * t**4 / 4096


def p2_eq53(t):
    s = t / 4 - 2
    return 35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7


def test_soft_step_is_eqs_51_53_and_its_derivatives_are_right():
    for t in np.linspace(0, 8, 33):
        assert soft_step(t / 8)[0] == pytest.approx(p1_eq51(t), abs=1e-13)
    for t in np.linspace(8, 12, 17):
        assert soft_step(t / 4 - 2)[0] == pytest.approx(p2_eq53(t), abs=1e-13)
    assert p1_eq51(8.0) == pytest.approx(1.0)  # DESIGN.md's known answer
    h = 1e-5
    for s in np.linspace(0.0, 1.0, 11):
        p = soft_step(s)
        for order in (1, 2, 3):
            fd = (soft_step(s + h)[order - 1] - soft_step(s - h)[order - 1]) / (2 * h)
            assert p[order] == pytest.approx(fd, abs=1e-6)
    for end in (0.0, 1.0):
        assert soft_step(end)[1:] == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)


def _circle(youbot, t_end=24.0):
    return CircleSegment(0.0, t_end, (-1.0, 0.0), 1.0, 1.3, 0.46, math.pi / 2, -math.pi / 2, _ArmIK(youbot.kin))


def test_base_reference_is_eqs_23_24_and_its_derivatives_match(youbot):
    seg = _circle(youbot)
    h = 1e-5
    for t in np.linspace(0.3, 23.7, 40):
        (x, y, th), (v, thd), (vd, thdd) = base_reference(seg.base(t))
        b = seg.base(t)
        assert v == pytest.approx(math.hypot(b.xd, b.yd))  # eq. 24
        assert math.cos(th) * b.yd - math.sin(th) * b.xd == pytest.approx(0.0, abs=1e-12)  # eq. 23
        plus, minus = base_reference(seg.base(t + h)), base_reference(seg.base(t - h))
        assert thd == pytest.approx((plus[0][2] - minus[0][2]) / (2 * h), abs=1e-7)
        assert vd == pytest.approx((plus[1][0] - minus[1][0]) / (2 * h), abs=1e-7)
        assert thdd == pytest.approx((plus[1][1] - minus[1][1]) / (2 * h), abs=1e-7)
        # finite differences of (x_d, y_d) themselves
        bp, bm = seg.base(t + h), seg.base(t - h)
        assert b.xd == pytest.approx((bp.x - bm.x) / (2 * h), abs=1e-8)
        assert b.yddd == pytest.approx((bp.ydd - bm.ydd) / (2 * h), abs=1e-7)


def test_heading_is_eq_49_unwrapped_over_one_cycle(youbot):
    seg = _circle(youbot)
    prev = None
    for t in np.linspace(0.0, 24.0, 2001):
        b = seg.base(t)
        th = base_reference(b)[0][2]
        n_c = 1 if t >= 24.0 else 0  # eq. 49: n_c = 1 at the end of the trajectory
        if b.xd == 0.0 and b.yd == 0.0 or math.hypot(b.xd, b.yd) < 1e-12:
            assert th == pytest.approx(math.pi / 2 + 2 * math.pi * n_c)
        else:
            # eq. 49 as printed is 2 pi-periodic piecewise; ours is continuous: equal modulo the cycle.
            diff = th - heading_eq49(b.xd, b.yd, 0)
            assert diff / (2 * math.pi) == pytest.approx(round(diff / (2 * math.pi)), abs=1e-9)
        if prev is not None:
            assert abs(th - prev) < 0.01  # continuous: no 2 pi jumps
        prev = th
    assert prev == pytest.approx(math.pi / 2 + 2 * math.pi)


def test_theta_dot_is_zero_where_v_is_zero():
    b = BaseDerivatives(1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, heading=math.pi / 2)
    q, eta, eta_dot = base_reference(b)
    assert q.tolist() == [1.0, 2.0, math.pi / 2] and eta.tolist() == [0.0, 0.0] and eta_dot.tolist() == [0.0, 0.0]


def test_circle_arm_reference_reaches_the_desired_pose_with_consistent_rates(youbot):
    """FK(q_d) = X_ed (eq. 48, 50) and X_ed_dot = J_e(q_d) q_d_dot with q_d_dot = S(q_d) eta_d."""
    seg = _circle(youbot)
    Lx = youbot.kin.L_x
    for t in np.linspace(0.5, 23.5, 25):
        q_d, eta_d, eta_dot_d = seg.sample(t)
        X = ee_pose(youbot.kin, q_d)
        b = seg.base(t)
        d = math.atan2(b.y, b.x + 1.0)
        d_ef = d + math.asin(Lx / 1.3)
        np.testing.assert_allclose(X[:3], [-1 + 1.3 * math.cos(d_ef), 1.3 * math.sin(d_ef), 0.46], atol=1e-9)
        assert X[3] == pytest.approx(math.pi / 2) and X[4] == pytest.approx(q_d[2] - math.pi / 2)
        th = q_d[2]
        qdot = np.r_[eta_d[0] * math.cos(th), eta_d[0] * math.sin(th), eta_d[1:]]
        h = 1e-5
        X_dot = (ee_pose(youbot.kin, seg.sample(t + h)[0]) - ee_pose(youbot.kin, seg.sample(t - h)[0])) / (2 * h)
        np.testing.assert_allclose(ee_jacobian(youbot.kin, q_d) @ qdot, X_dot, atol=1e-7)
        # the stencil's second derivative against a finite difference of its first
        acc = (seg.sample(t + h)[1][2:] - seg.sample(t - h)[1][2:]) / (2 * h)
        np.testing.assert_allclose(eta_dot_d[2:], acc, atol=1e-5)


def test_box_master_stages_join_continuously_and_stage_1_ends_at_the_papers_angles(youbot):
    traj = _trajectory(BoxMasterReference(kind="box_master"), youbot, elbow=1)
    Lx = youbot.kin.L_x
    s8 = traj.sample(8.0)
    np.testing.assert_allclose(s8.q_d[3:], [math.pi / 2, -0.222635, 1.63105, 0.162383, 0.0], atol=1e-5)
    np.testing.assert_allclose(s8.q_d[:3], [4.0, 2 - Lx, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(ee_pose(youbot.kin, s8.q_d)[:3], [4.35, 2.0, 0.46], atol=1e-9)
    for tb in (8.0, 12.0, 20.0):
        a, b = traj.sample(tb - 1e-7), traj.sample(tb + 1e-7)
        assert a.stage + 1 == b.stage
        np.testing.assert_allclose(a.q_d, b.q_d, atol=1e-6)
        np.testing.assert_allclose(a.eta_d, b.eta_d, atol=1e-5)
    s12 = traj.sample(12.0)
    np.testing.assert_allclose(ee_pose(youbot.kin, s12.q_d)[:3], [4.402, 2.0, 0.46], atol=1e-9)
    # stage 4: base on the unit circle about (3, 2 - L_x); end effector at r_ef,A (eq. 55)
    r_ef = math.hypot(Lx, 1.0 + 0.4 + 0.002)
    for t in np.linspace(20.5, 59.5, 14):
        s = traj.sample(t)
        assert math.hypot(s.q_d[0] - 3.0, s.q_d[1] - (2 - Lx)) == pytest.approx(1.0)
        X = ee_pose(youbot.kin, s.q_d)
        assert math.hypot(X[0] - 3.0, X[1] - (2 - Lx)) == pytest.approx(r_ef)
        assert s.stage == 3


def test_trajectory_holds_its_end(youbot):
    traj = _trajectory(CircleReference(kind="circle", t_end_s=24.0, centre_m=(-1, 0), r_d_m=1, r_ef_m=1.3,
                                       z_ef_m=0.46), youbot, elbow=1)
    end, after = traj.sample(24.0), traj.sample(25.0)
    np.testing.assert_allclose(after.q_d, end.q_d)
    assert not after.eta_d.any() and not after.eta_dot_d.any()


@pytest.mark.parametrize("kind", ["box", "circle"])
def test_reference_table_rows_equal_the_trajectory_sampled_one_time_at_a_time(youbot, kind):
    """The table solves each stage's ticks in one pass; a row must be what sampling that tick alone
    gives, at the stage joins and past the end (held, at rest) too."""
    from mmr_server.control.references import ReferenceTable

    ref = (BoxMasterReference(kind="box_master") if kind == "box" else
           CircleReference(kind="circle", t_end_s=24.0, centre_m=(-1, 0), r_d_m=1, r_ef_m=1.3, z_ef_m=0.46))
    traj = _trajectory(ref, youbot, elbow=1)
    period_s = 0.0028
    n_ticks = round((traj.t_end + 0.5) / period_s)
    table = ReferenceTable(traj, period_s, n_ticks, youbot.n)
    joins = [round(seg.t1 / period_s) for seg in traj.segments]
    ticks = sorted({0, 1, n_ticks - 1, *joins, *(j + 1 for j in joins if j + 1 < n_ticks),
                    *np.random.default_rng(3).integers(0, n_ticks, 40).tolist()})
    for k in ticks:
        s = traj.sample(k * period_s)
        owner = next((i for i, seg in enumerate(traj.segments) if k * period_s <= seg.t1), len(joins) - 1)
        assert table.stage[k] == s.stage == owner  # a stage owns t0 < t <= t1
        np.testing.assert_allclose(table.q_d[k], s.q_d, rtol=0, atol=1e-13)
        np.testing.assert_allclose(table.eta_d[k], s.eta_d, rtol=0, atol=1e-10)
        np.testing.assert_allclose(table.eta_dot_d[k], s.eta_dot_d, rtol=0, atol=1e-7)
    assert not table.eta_d[-1].any() and not table.eta_dot_d[-1].any()  # past the end: held
