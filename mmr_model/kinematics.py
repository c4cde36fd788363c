"""Forward kinematics (eqs. 16-19), the end-effector Jacobian and inverse kinematics (Sec. 2.3.2).

The arm family is the youBot's: joint 1 turns about the vertical, then pitch joints in one plane,
then optionally a roll joint along the last link. eqs. 16-17 are the n_m = 5 instance; the formulas
here are written for any number of pitch joints and reduce to them exactly.

End-effector pose X_e = [x_ef, y_ef, z_ef, psi_ef, zeta_ef] (eq. 14), psi = sum of the pitch angles
(eq. 19), zeta = theta - phi_1 (eq. 18).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .description import RobotDescription

__all__ = [
    "IKError",
    "Kinematics",
    "OutOfReachError",
    "ee_jacobian",
    "ee_pose",
    "ee_positions",
    "forward_kinematics",
    "inverse_kinematics",
    "inverse_kinematics_many",
]


class IKError(ValueError):
    """Inverse kinematics has no solution for the requested pose."""


class OutOfReachError(IKError):
    """The requested end-effector position lies outside the arm's workspace."""


@dataclass(frozen=True, slots=True)
class Kinematics:
    """The constants of eq. 17 for one description (immutable; build once)."""

    n_m: int
    L_x: float
    r_b: float
    z0: float  # height of the first pitch joint: h_b + h_c + L_b + L_1
    pitch_joints: tuple[int, ...]  # arm indices of the pitch joints
    pitch_lengths: tuple[float, ...]  # L_i per pitch link; the last includes a roll link's length
    roll_joint: int | None

    @classmethod
    def from_description(cls, desc: RobotDescription) -> Kinematics:
        base, fixed, arm = desc.base, desc.fixed_link, desc.arm
        pitch = desc.pitch_indices
        lengths = [arm[i].L for i in pitch]
        roll = len(arm) - 1 if desc.has_roll else None
        if roll is not None:
            lengths[-1] += arm[roll].L  # eq. 17: (L_4 + L_5) along the same axis
        return cls(
            n_m=len(arm),
            L_x=base.L_x,
            r_b=arm[0].r_b,
            z0=base.h_b + base.h_c + fixed.L_b + arm[0].L,
            pitch_joints=pitch,
            pitch_lengths=tuple(lengths),
            roll_joint=roll,
        )


def _planar(kin: Kinematics, phi: np.ndarray) -> tuple[float, float, list[float], list[float]]:
    """Reach r (from joint 1's axis), height z and their partials w.r.t. each pitch angle."""
    s = 0.0
    sines, cosines = [], []
    for idx in kin.pitch_joints:
        s += phi[idx]
        sines.append(math.sin(s))
        cosines.append(math.cos(s))
    r = kin.r_b
    z = kin.z0
    dr, dz = [0.0] * len(sines), [0.0] * len(sines)
    acc_r = acc_z = 0.0
    for k in range(len(sines) - 1, -1, -1):
        length = kin.pitch_lengths[k]
        r += length * sines[k]
        z += length * cosines[k]
        acc_r += length * cosines[k]
        acc_z -= length * sines[k]
        dr[k], dz[k] = acc_r, acc_z
    return r, z, dr, dz


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


_FLIP_Y = np.diag([-1.0, 1.0, -1.0])  # eq. 16 at q = 0: the gripper frame is turned by pi about y


def forward_kinematics(kin: Kinematics, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End-effector position ^0P_e (eq. 17) and rotation ^0R_e (eq. 16) in {0}."""
    x, y, theta = q[0], q[1], q[2]
    phi = q[3:]
    r, z, _, _ = _planar(kin, phi)
    gamma = theta - phi[0]  # the arm's azimuth: eq. 17's cos(phi_1 - theta), -sin(phi_1 - theta)
    pos = np.array(
        [
            x + kin.L_x * math.cos(theta) + r * math.cos(gamma),
            y + kin.L_x * math.sin(theta) + r * math.sin(gamma),
            z,
        ]
    )
    psi = sum(phi[i] for i in kin.pitch_joints)
    roll = phi[kin.roll_joint] if kin.roll_joint is not None else 0.0
    rot = _rot_z(gamma) @ _rot_y(psi) @ _rot_z(-roll) @ _FLIP_Y  # eq. 16
    return pos, rot


def ee_pose(kin: Kinematics, q: np.ndarray) -> np.ndarray:
    """X_e = [x_ef, y_ef, z_ef, psi_ef, zeta_ef] (eqs. 14, 17-19)."""
    x, y, theta = q[0], q[1], q[2]
    phi = q[3:]
    r, z, _, _ = _planar(kin, phi)
    gamma = theta - phi[0]
    return np.array(
        [
            x + kin.L_x * math.cos(theta) + r * math.cos(gamma),
            y + kin.L_x * math.sin(theta) + r * math.sin(gamma),
            z,
            sum(phi[i] for i in kin.pitch_joints),  # eq. 19
            gamma,  # eq. 18
        ]
    )


def ee_positions(kin: Kinematics, q: np.ndarray) -> np.ndarray:
    """^0P_e (eq. 17) for every row of q (K x n): ee_pose's first three entries, in one array pass
    (the summary and the trace need it for every tick of a run: ~0.5 s row by row for a 60 s pair)."""
    q = np.asarray(q, dtype=float)
    theta, phi = q[:, 2], q[:, 3:]
    r = np.full(q.shape[0], kin.r_b)
    z = np.full(q.shape[0], kin.z0)
    s = np.cumsum(phi[:, list(kin.pitch_joints)], axis=1)  # each pitch link's angle from the vertical
    for k, length in enumerate(kin.pitch_lengths):
        r += length * np.sin(s[:, k])
        z += length * np.cos(s[:, k])
    gamma = theta - phi[:, 0]
    out = np.empty((q.shape[0], 3))
    out[:, 0] = q[:, 0] + kin.L_x * np.cos(theta) + r * np.cos(gamma)
    out[:, 1] = q[:, 1] + kin.L_x * np.sin(theta) + r * np.sin(gamma)
    out[:, 2] = z
    return out


def ee_jacobian(kin: Kinematics, q: np.ndarray) -> np.ndarray:
    """J_e(q), 5 x n, with dX_e/dt = J_e(q) q_dot (eq. 6's J_e for the pose of eq. 14)."""
    theta = q[2]
    phi = q[3:]
    r, _, dr, dz = _planar(kin, phi)
    gamma = theta - phi[0]
    cg, sg = math.cos(gamma), math.sin(gamma)
    ct, st = math.cos(theta), math.sin(theta)
    J = np.zeros((5, 3 + kin.n_m))
    J[0, 0] = 1.0
    J[1, 1] = 1.0
    J[0, 2] = -kin.L_x * st - r * sg
    J[1, 2] = kin.L_x * ct + r * cg
    J[0, 3] = r * sg
    J[1, 3] = -r * cg
    for k, idx in enumerate(kin.pitch_joints):
        col = 3 + idx
        J[0, col] = dr[k] * cg
        J[1, col] = dr[k] * sg
        J[2, col] = dz[k]
        J[3, col] = 1.0
    J[4, 2] = 1.0
    J[4, 3] = -1.0
    return J


def _wrap_near(angle: float, ref: float) -> float:
    return angle + 2.0 * math.pi * round((ref - angle) / (2.0 * math.pi))


def inverse_kinematics(
    kin: Kinematics,
    pose: np.ndarray,
    base_xy: tuple[float, float] | np.ndarray,
    theta: float,
    *,
    phi_roll: float = 0.0,
    previous: np.ndarray | None = None,
    elbow: int = 1,
    lateral_tol_m: float = 1e-6,
) -> np.ndarray:
    """Arm angles for a desired pose X_ed and base position/heading (Sec. 2.3.2).

    phi_1 comes from zeta (eq. 18); the pitch angles from eq. 17 and psi (eq. 19) in closed form
    (a planar two-link problem after removing the last link). With `previous` the branch and every
    angle's 2 pi multiple are chosen closest to it, so a trajectory stays continuous; without it
    `elbow` (+1/-1) picks the sign of the second pitch angle. The roll angle does not move the end
    effector and is set to `phi_roll`.
    """
    x, y, z, psi, zeta = (float(v) for v in pose)
    pitches = kin.pitch_joints
    if len(pitches) not in (2, 3):
        raise IKError(f"closed-form IK handles arms with 2 or 3 pitch joints, this one has {len(pitches)}")
    phi = np.zeros(kin.n_m)
    phi[0] = theta - zeta  # eq. 18
    ax = base_xy[0] + kin.L_x * math.cos(theta)
    ay = base_xy[1] + kin.L_x * math.sin(theta)
    dx, dy = x - ax, y - ay
    reach = dx * math.cos(zeta) + dy * math.sin(zeta)
    lateral = -dx * math.sin(zeta) + dy * math.cos(zeta)
    if abs(lateral) > lateral_tol_m:
        raise OutOfReachError(
            f"end effector ({x:.6g}, {y:.6g}) is {lateral:.3g} m off the arm's plane for zeta={zeta:.6g} rad"
        )
    rw, hw = reach - kin.r_b, z - kin.z0
    if len(pitches) == 3:  # remove the last link, whose direction psi fixes (eq. 19)
        last = kin.pitch_lengths[2]
        rw -= last * math.sin(psi)
        hw -= last * math.cos(psi)
    l1, l2 = kin.pitch_lengths[0], kin.pitch_lengths[1]
    c = (rw * rw + hw * hw - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if c > 1.0 + 1e-12 or c < -1.0 - 1e-12:
        dist = math.hypot(rw, hw)
        raise OutOfReachError(
            f"wrist point at {dist:.4f} m from joint 2, the arm reaches {abs(l1 - l2):.4f}..{l1 + l2:.4f} m"
        )
    c = min(1.0, max(-1.0, c))
    candidates = []
    for sign in (1.0, -1.0):
        a2 = sign * math.acos(c)
        a1 = math.atan2(rw, hw) - math.atan2(l2 * math.sin(a2), l1 + l2 * math.cos(a2))
        sol = [a1, a2] + ([psi - a1 - a2] if len(pitches) == 3 else [])
        candidates.append(sol)
    if previous is not None:
        prev = [float(previous[i]) for i in pitches]
        unwrapped = [[_wrap_near(a, p) for a, p in zip(sol, prev, strict=True)] for sol in candidates]
        best = min(unwrapped, key=lambda s: sum((a - p) ** 2 for a, p in zip(s, prev, strict=True)))
        phi[0] = _wrap_near(phi[0], float(previous[0]))
    else:
        best = candidates[0] if elbow >= 0 else candidates[1]
        best = [math.remainder(a, 2.0 * math.pi) for a in best]
    for idx, a in zip(pitches, best, strict=True):
        phi[idx] = a
    if kin.roll_joint is not None:
        phi[kin.roll_joint] = phi_roll
    return phi


def inverse_kinematics_many(
    kin: Kinematics,
    poses: np.ndarray,
    base_xy: np.ndarray,
    theta: np.ndarray,
    *,
    phi_roll: float = 0.0,
    elbow: int = 1,
    lateral_tol_m: float = 1e-6,
) -> np.ndarray:
    """`inverse_kinematics` without `previous`, for K poses at once: rows of `poses` (K x 5),
    `base_xy` (K x 2) and `theta` (K), the same closed form and the same `elbow` branch; K x n_m.

    A whole trajectory's references are solved in one pass instead of one Python call per sample.
    A row it cannot solve raises the error `inverse_kinematics` raises for that row (the first such
    row).
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 5)
    base_xy = np.asarray(base_xy, dtype=float).reshape(-1, 2)
    theta = np.asarray(theta, dtype=float).reshape(-1)
    pitches = kin.pitch_joints
    if len(pitches) not in (2, 3):
        raise IKError(f"closed-form IK handles arms with 2 or 3 pitch joints, this one has {len(pitches)}")
    x, y, z, psi, zeta = poses.T
    phi = np.zeros((poses.shape[0], kin.n_m))
    phi[:, 0] = theta - zeta  # eq. 18
    dx = x - (base_xy[:, 0] + kin.L_x * np.cos(theta))
    dy = y - (base_xy[:, 1] + kin.L_x * np.sin(theta))
    cz, sz = np.cos(zeta), np.sin(zeta)
    reach = dx * cz + dy * sz
    lateral = -dx * sz + dy * cz
    rw, hw = reach - kin.r_b, z - kin.z0
    if len(pitches) == 3:  # remove the last link, whose direction psi fixes (eq. 19)
        last = kin.pitch_lengths[2]
        rw = rw - last * np.sin(psi)
        hw = hw - last * np.cos(psi)
    l1, l2 = kin.pitch_lengths[0], kin.pitch_lengths[1]
    c = (rw * rw + hw * hw - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    bad = (np.abs(lateral) > lateral_tol_m) | (c > 1.0 + 1e-12) | (c < -1.0 - 1e-12)
    if bad.any():
        i = int(np.argmax(bad))
        inverse_kinematics(kin, poses[i], base_xy[i], float(theta[i]), phi_roll=phi_roll, elbow=elbow,
                           lateral_tol_m=lateral_tol_m)
        raise AssertionError(f"row {i}: refused by the batch, solved one by one")  # the two must agree
    a2 = (1.0 if elbow >= 0 else -1.0) * np.arccos(np.clip(c, -1.0, 1.0))
    a1 = np.arctan2(rw, hw) - np.arctan2(l2 * np.sin(a2), l1 + l2 * np.cos(a2))
    sol = [a1, a2] + ([psi - a1 - a2] if len(pitches) == 3 else [])
    two_pi = 2.0 * math.pi
    for idx, a in zip(pitches, sol, strict=True):
        phi[:, idx] = a - two_pi * np.round(a / two_pi)  # math.remainder(a, 2 pi): n rounded half to even
    if kin.roll_joint is not None:
        phi[:, kin.roll_joint] = phi_roll
    return phi
