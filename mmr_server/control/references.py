"""Desired trajectories q_d(t), eta_d(t), eta_dot_d(t): the paper's circle (eqs. 48-50) and the
four box-carrying stages of the master (eqs. 51-55).

A trajectory is a list of segments in time. Each segment gives its base path (x_d, y_d and their
derivatives up to the third, analytically) and its arm angles (by inverse kinematics of a desired
end-effector pose, or by joint interpolation). The base references follow eqs. 23-24: theta_d is the
direction of motion, unwrapped continuously (eq. 49), v_d the speed, theta_dot_d by eq. 24 and set to
0 where v_d = 0 (Sec. 5.1); v_dot_d and theta_ddot_d by differentiating eq. 24 analytically.

The arm's rates come from a 5-point central difference of the closed-form IK inside the segment
(each segment's formulas extend smoothly past its ends, so the stencil never straddles two stages):
h = 1 ms gives a truncation error ~h^4/30 |phi^(5)| and a rounding error ~1e-12 rad/s for phi_dot_d,
~1e-9 rad/s^2 for phi_ddot_d (tests check it against the Jacobian relation X_dot = J_e q_dot).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from mmr_model import Kinematics, inverse_kinematics_many

__all__ = [
    "ArmPoseSegment",
    "BaseDerivatives",
    "CircleSegment",
    "JointInterpolationSegment",
    "ReferenceSample",
    "ReferenceTable",
    "Segment",
    "Trajectory",
    "base_reference",
    "heading_eq49",
    "soft_step",
]

_H_S = 1e-3  # stencil step for the arm's derivatives


def soft_step(s: float) -> tuple[float, float, float, float]:
    """p(s) = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7 and its first three derivatives (eqs. 51, 53).

    p(0) = 0, p(1) = 1, and p', p'', p''' vanish at both ends, so stages join smoothly.
    p_1(t) of eq. 51 is p(t / 8); p_2(t) of eq. 53 is p(t / 4 - 2).
    """
    s2 = s * s
    s3 = s2 * s
    s4 = s3 * s
    p = s4 * (35.0 - 84.0 * s + 70.0 * s2 - 20.0 * s3)
    dp = 140.0 * s3 * (1.0 - s) ** 3
    ddp = 420.0 * s2 * (1.0 - s) ** 2 * (1.0 - 2.0 * s)
    dddp = 840.0 * s * (1.0 - s) * (1.0 - 5.0 * s + 5.0 * s2)
    return p, dp, ddp, dddp


@dataclass(frozen=True, slots=True)
class BaseDerivatives:
    """x_d, y_d and their time derivatives up to the third, and the analytic heading."""

    x: float
    y: float
    xd: float
    yd: float
    xdd: float
    ydd: float
    xddd: float
    yddd: float
    heading: float  # continuous theta_d, used where v_d = 0 and as the unwrapping branch


def heading_eq49(xd: float, yd: float, n_c: int) -> float:
    """theta_d as eq. 49 prints it (with n_c completed cycles); used to cross-check the analytic one."""
    if xd == 0.0 and yd == 0.0:
        return math.pi / 2 + 2 * math.pi * n_c
    a = math.atan2(yd, xd)
    if yd > 0.0 and xd < 0.0:
        return a + 2 * math.pi * n_c
    if yd < 0.0 or (xd > 0.0 and yd > 0.0):
        return a + 2 * math.pi + 2 * math.pi * n_c
    return a + 2 * math.pi * n_c  # the axis cases eq. 49 leaves open: atan2 is already right


_V_EPS = 1e-12  # below this speed the heading is undefined and eq. 24 is 0/0


def base_reference(b: BaseDerivatives) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_d, y_d, theta_d), (v_d, theta_dot_d), (v_dot_d, theta_ddot_d) by eqs. 23-24.

    Fields may be floats or arrays of one shape; the results stack them on a last axis (3, 2, 2).
    """
    x, y, xd, yd, xdd, ydd, xddd, yddd, heading = np.broadcast_arrays(
        *(np.asarray(f, dtype=float) for f in (b.x, b.y, b.xd, b.yd, b.xdd, b.ydd, b.xddd, b.yddd, b.heading))
    )
    v2 = xd * xd + yd * yd
    v = np.sqrt(v2)
    moving = v >= _V_EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.arctan2(yd, xd)  # eq. 23, then onto the analytic branch (eq. 49's 2 pi n_c)
        theta = theta + 2.0 * np.pi * np.round((heading - theta) / (2.0 * np.pi))
        theta_dot = (xd * ydd - xdd * yd) / v2  # eq. 24
        v_dot = (xd * xdd + yd * ydd) / v
        theta_ddot = (xd * yddd - xddd * yd) / v2 - 2.0 * theta_dot * v_dot / v
    # Sec. 5.1: theta_dot_d = 0 where v_d = 0. Starting from rest the speed grows like |a| t.
    theta = np.where(moving, theta, heading)
    v_dot = np.where(moving, v_dot, np.hypot(xdd, ydd))
    v, theta_dot, theta_ddot = (np.where(moving, a, 0.0) for a in (v, theta_dot, theta_ddot))
    return np.stack([x, y, theta], -1), np.stack([v, theta_dot], -1), np.stack([v_dot, theta_ddot], -1)


class Segment(ABC):
    """One stage of a trajectory on t0 < t <= t1 (the first segment also owns t0).

    `base`, `arm` and `sample` take a time or an array of times: a whole run's ticks are sampled in
    one pass (`ReferenceTable`).
    """

    t0: float
    t1: float

    @abstractmethod
    def base(self, t) -> BaseDerivatives: ...

    @abstractmethod
    def arm(self, t, base_q: np.ndarray) -> np.ndarray:
        """Arm angles phi_d at t (..., n_m), given the base's desired (x_d, y_d, theta_d) at t (..., 3)."""

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        qb, eb, ebd = base_reference(self.base(t))
        phis = []
        for j in (-2, -1, 1, 2):
            tj = t + j * _H_S
            phis.append(self.arm(tj, base_reference(self.base(tj))[0]))
        phi = self.arm(t, qb)
        pm2, pm1, pp1, pp2 = phis
        h = _H_S
        phi_dot = (pm2 - 8.0 * pm1 + 8.0 * pp1 - pp2) / (12.0 * h)
        phi_ddot = (-pm2 + 16.0 * pm1 - 30.0 * phi + 16.0 * pp1 - pp2) / (12.0 * h * h)
        return (np.concatenate([qb, phi], -1), np.concatenate([eb, phi_dot], -1),
                np.concatenate([ebd, phi_ddot], -1))


@dataclass(frozen=True)
class _ArmIK:
    """What an IK-driven segment needs: the kinematics and the IK branch."""

    kin: Kinematics
    elbow: int = 1
    phi_roll: float = 0.0

    def solve(self, pose: np.ndarray, base_q: np.ndarray) -> np.ndarray:
        """phi (..., n_m) for poses (..., 5) and base (x, y, theta) (..., 3)."""
        pose, base_q = np.asarray(pose), np.asarray(base_q).reshape(-1, 3)
        phi = inverse_kinematics_many(
            self.kin, pose, base_q[:, :2], base_q[:, 2], elbow=self.elbow, phi_roll=self.phi_roll,
            lateral_tol_m=1e-7,
        )
        return phi.reshape(pose.shape[:-1] + (self.kin.n_m,))


@dataclass(frozen=True)
class CircleSegment(Segment):
    """eqs. 48-50 (and eq. 55, the box's fourth stage): base on a circle, end effector on a wider one.

    delta(tau) = 2 pi tau / T - sin(2 pi tau / T), tau = t - t0, T = t1 - t0; the base at radius r_d,
    the end effector at radius r_ef, delta_ef = delta + asin(L_x / r_ef), height z_ef, psi_ef fixed,
    zeta_ef = theta_d + zeta_offset (eq. 50: -pi/2). Counter-clockwise, theta_d = delta + pi/2 + 2 pi k.
    """

    t0: float
    t1: float
    centre: tuple[float, float]
    r_d: float
    r_ef: float
    z_ef: float
    psi_ef: float
    zeta_offset: float
    ik: _ArmIK
    heading0: float = math.pi / 2  # theta_d at delta = 0 (the branch of eq. 49)

    def _delta(self, t):
        w = 2.0 * math.pi / (self.t1 - self.t0)
        tau = np.asarray(t, dtype=float) - self.t0
        s, c = np.sin(w * tau), np.cos(w * tau)
        return w * tau - s, w * (1.0 - c), w * w * s, w * w * w * c

    def base(self, t) -> BaseDerivatives:
        d, dd, ddd, dddd = self._delta(t)
        r = self.r_d
        s, c = np.sin(d), np.cos(d)
        return BaseDerivatives(
            x=self.centre[0] + r * c,
            y=self.centre[1] + r * s,
            xd=-r * s * dd,
            yd=r * c * dd,
            xdd=-r * c * dd * dd - r * s * ddd,
            ydd=-r * s * dd * dd + r * c * ddd,
            xddd=r * s * dd**3 - 3.0 * r * c * dd * ddd - r * s * dddd,
            yddd=-r * c * dd**3 - 3.0 * r * s * dd * ddd + r * c * dddd,
            heading=d + self.heading0,
        )

    def arm(self, t, base_q: np.ndarray) -> np.ndarray:
        d_ef = self._delta(t)[0] + math.asin(self.ik.kin.L_x / self.r_ef)
        x = self.centre[0] + self.r_ef * np.cos(d_ef)
        y = self.centre[1] + self.r_ef * np.sin(d_ef)
        zeta = base_q[..., 2] + self.zeta_offset  # eq. 50
        pose = np.stack([x, y, np.full_like(x, self.z_ef), np.full_like(x, self.psi_ef), zeta], -1)
        return self.ik.solve(pose, base_q)


@dataclass(frozen=True)
class JointInterpolationSegment(Segment):
    """eq. 51 (first stage): the base on a straight line, the joints interpolated, both by p(s).

    Base from (x0, y0) to (x1, y1) as x0 + (x1 - x0) p(tau / T); phi_d = phi0 + (phi1 - phi0) p(tau / T).
    """

    t0: float
    t1: float
    start_xy: tuple[float, float]
    end_xy: tuple[float, float]
    phi0: tuple[float, ...]
    phi1: tuple[float, ...]
    heading: float  # the line's direction (eq. 49 gives pi/2 for motion along +y)

    def _p(self, t):
        T = self.t1 - self.t0
        p, dp, ddp, dddp = soft_step((np.asarray(t, dtype=float) - self.t0) / T)
        return p, dp / T, ddp / T**2, dddp / T**3

    def base(self, t) -> BaseDerivatives:
        p, dp, ddp, dddp = self._p(t)
        dx = self.end_xy[0] - self.start_xy[0]
        dy = self.end_xy[1] - self.start_xy[1]
        return BaseDerivatives(
            x=self.start_xy[0] + dx * p,
            y=self.start_xy[1] + dy * p,
            xd=dx * dp,
            yd=dy * dp,
            xdd=dx * ddp,
            ydd=dy * ddp,
            xddd=dx * dddp,
            yddd=dy * dddp,
            heading=np.full_like(p, self.heading),
        )

    def arm(self, t, base_q: np.ndarray) -> np.ndarray:
        p = self._p(t)[0][..., None]
        a, b = np.asarray(self.phi0), np.asarray(self.phi1)
        return a + (b - a) * p


@dataclass(frozen=True)
class ArmPoseSegment(Segment):
    """eqs. 53-54 (second and third stages): the base at rest, the end effector moved by p(s).

    X_ed = X0 + (X1 - X0) p(tau / T) (X0 = X1 holds the pose), phi_d by IK.
    """

    t0: float
    t1: float
    base_xy: tuple[float, float]
    heading: float
    pose0: tuple[float, ...]
    pose1: tuple[float, ...]
    ik: _ArmIK

    def base(self, t) -> BaseDerivatives:
        z = np.zeros_like(np.asarray(t, dtype=float))
        x, y = self.base_xy
        return BaseDerivatives(x + z, y + z, z, z, z, z, z, z, self.heading + z)

    def arm(self, t, base_q: np.ndarray) -> np.ndarray:
        p = soft_step((np.asarray(t, dtype=float) - self.t0) / (self.t1 - self.t0))[0][..., None]
        a, b = np.asarray(self.pose0), np.asarray(self.pose1)
        return self.ik.solve(a + (b - a) * p, base_q)


@dataclass(frozen=True)
class ReferenceSample:
    q_d: np.ndarray
    eta_d: np.ndarray
    eta_dot_d: np.ndarray
    stage: int


class Trajectory:
    """Segments end to end; before the first and after the last the ends are held."""

    def __init__(self, segments: list[Segment]):
        if not segments:
            raise ValueError("a trajectory needs at least one segment")
        for a, b in zip(segments, segments[1:], strict=False):
            if not math.isclose(a.t1, b.t0, abs_tol=1e-12):
                raise ValueError(f"segments must join: one ends at {a.t1} s, the next starts at {b.t0} s")
        self.segments = tuple(segments)
        self.t_end = segments[-1].t1
        self._t1 = np.array([seg.t1 for seg in segments])

    def stage_at(self, t):
        """The stage owning t: the first whose t1 >= t (the last one after the end); t may be an array."""
        return np.minimum(np.searchsorted(self._t1, t, side="left"), len(self.segments) - 1)

    def sample_many(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q_d, eta_d, eta_dot_d and the stage at every time of `t` (1-D), each segment in one pass."""
        t = np.asarray(t, dtype=float)
        stage = self.stage_at(t)
        out = None
        for i, seg in enumerate(self.segments):
            rows = np.flatnonzero(stage == i)
            if rows.size == 0:
                continue
            tc = np.clip(t[rows], seg.t0, seg.t1)
            q_d, eta_d, eta_dot_d = seg.sample(tc)
            held = tc != t[rows]  # held end: at rest there
            eta_d[held] = 0.0
            eta_dot_d[held] = 0.0
            if out is None:
                n = q_d.shape[-1]
                out = (np.empty((t.size, n)), np.empty((t.size, n - 1)), np.empty((t.size, n - 1)))
            for a, v in zip(out, (q_d, eta_d, eta_dot_d), strict=True):
                a[rows] = v
        return (*out, stage)

    def sample(self, t: float) -> ReferenceSample:
        q_d, eta_d, eta_dot_d, stage = self.sample_many(np.array([t]))
        return ReferenceSample(q_d[0], eta_d[0], eta_dot_d[0], int(stage[0]))


class ReferenceTable:
    """A trajectory sampled at every tick t_k = k * period, computed once before the run.

    The control loop then reads row k: no IK, no allocation on the hot path.
    """

    def __init__(self, trajectory: Trajectory, period_s: float, n_ticks: int, n: int):
        self.period_s = period_s
        q_d, eta_d, eta_dot_d, stage = trajectory.sample_many(np.arange(n_ticks) * period_s)
        if q_d.shape[1] != n:
            raise ValueError(f"the trajectory has {q_d.shape[1]} coordinates, the robot {n}")
        self.q_d, self.eta_d, self.eta_dot_d = q_d, eta_d, eta_dot_d
        self.stage = stage.astype(np.int16)
        for a in (self.q_d, self.eta_d, self.eta_dot_d, self.stage):
            a.setflags(write=False)

    def __len__(self) -> int:
        return self.q_d.shape[0]
