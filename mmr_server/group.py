"""One synchronized group's control step, as pure code: measurements in, commands out, a row logged.

The hot path per tick and robot: frame transform (eq. 46) -> reference (a table row, or the leader's
state through f_(j->i), eqs. 52/56) -> coupling terms (eq. 45) -> control law (eq. 28 / eq. 44) ->
saturation -> finite check -> wheel split (eq. 47), the arithmetic compiled (control/laws.py's
kernels; the Python laws there are the reference they are tested against). No I/O, no logging; the
row of the `RunLog` is written into preallocated arrays that trace writers and summaries read later. What only the log
needs (end-effector poses, the values behind conditions 39-40) is not computed on the tick:
`fill_derived` computes it afterwards, in the summary or the trace worker's process.

The same `GroupController` runs in the in-process simulation (sim.py), in lockstep over sockets and
in real time; only the source of the measurements differs. The plan it reads is `plan.py`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mmr_model import ee_pose, ee_positions
from mmr_model.compiled import ChainArrays, Scratch

from .control.estimation import GroupEstimator
from .control.frames import measurement_to_world, origin_array
from .control.laws import (
    B_ACCEL,
    B_ETA,
    B_ETA_D,
    B_ETA_DOT_D,
    B_Q,
    B_Q_D,
    B_TAU_SAT,
    B_U_SYNC,
    B_WHEEL,
    LAW_NON_FINITE,
    LawWorkspace,
    coupling_step,
    law_step,
    new_bank,
    wrap_angle,
)
from .control.stability import stability_rows, stability_values
from .plan import GroupPlan

__all__ = [
    "GroupController",
    "GroupFault",
    "RobotLog",
    "RunLog",
    "fill_derived",
]


class GroupFault(RuntimeError):
    """The control step cannot produce a safe command for `robot_id`; the group must stop."""

    def __init__(self, robot_id: str, reason: str):
        super().__init__(f"robot {robot_id}: {reason}")
        self.robot_id = robot_id
        self.reason = reason


@dataclass(eq=False)
class RobotLog:
    """Per-tick records of one robot, preallocated for the whole run (row k = tick k)."""

    n: int
    n_ticks: int
    n_edges: int
    q: np.ndarray = field(init=False)
    eta: np.ndarray = field(init=False)
    q_d: np.ndarray = field(init=False)
    eta_d: np.ndarray = field(init=False)
    eta_dot_d: np.ndarray = field(init=False)
    e_q: np.ndarray = field(init=False)
    e_eta: np.ndarray = field(init=False)
    e_r: np.ndarray = field(init=False)
    tau_law: np.ndarray = field(init=False)  # eq. 28/44 before saturation
    tau_red: np.ndarray = field(init=False)  # what was sent
    clamped: np.ndarray = field(init=False)
    ee: np.ndarray = field(init=False)
    ee_d: np.ndarray = field(init=False)
    stability: np.ndarray = field(init=False)  # lhs of (39), ||e_beta||, bound of (40)
    eps: np.ndarray = field(init=False)  # coupling errors, one per edge
    stage: np.ndarray = field(init=False)

    alloc: Callable[[tuple[int, ...], float, type], np.ndarray] = field(default=np.full, repr=False)

    def __post_init__(self) -> None:
        # Every array comes from `alloc(shape, fill, dtype)`, in this fixed order: np.full normally, or
        # an arena in shared memory that another process (the trace worker) attaches to in the same order.
        K, n, a = self.n_ticks, self.n, self.alloc
        f8, nan = np.float64, np.nan
        self.q = a((K, n), nan, f8)
        self.eta = a((K, n - 1), nan, f8)
        self.q_d = a((K, n), nan, f8)
        self.eta_d = a((K, n - 1), nan, f8)
        self.eta_dot_d = a((K, n - 1), nan, f8)
        self.e_q = a((K, n), nan, f8)
        self.e_eta = a((K, n - 1), nan, f8)
        self.e_r = a((K, 3), nan, f8)
        self.tau_law = a((K, n - 1), nan, f8)
        self.tau_red = a((K, n - 1), nan, f8)
        self.clamped = a((K,), False, np.bool_)
        self.ee = a((K, 3), nan, f8)
        self.ee_d = a((K, 3), nan, f8)
        self.stability = a((K, 3), nan, f8)
        self.eps = a((K, self.n_edges, n), nan, f8)
        self.stage = a((K,), -1, np.int16)


@dataclass(eq=False)
class RunLog:
    """The run's per-tick records for every robot; `ticks_done` rows are complete."""

    period_s: float
    robot_ids: tuple[str, ...]
    robots: tuple[RobotLog, ...]
    ticks_done: int = 0
    derived_done: int = 0  # rows whose log-only values `fill_derived` has computed (this process)

    def robot(self, robot_id: str) -> RobotLog:
        return self.robots[self.robot_ids.index(robot_id)]

    @classmethod
    def for_plan(cls, plan: GroupPlan, alloc=np.full) -> RunLog:
        """The empty log of a run of `plan` (arrays from `alloc`, see RobotLog)."""
        return cls(
            period_s=plan.period_s,
            robot_ids=tuple(r.robot_id for r in plan.robots),
            robots=tuple(RobotLog(r.n, plan.n_ticks, len(r.edges), alloc) for r in plan.robots),
        )

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(self.ticks_done) * self.period_s


@dataclass(eq=False)
class _RobotScratch:
    """One robot's per-tick arrays: views into its bank (laws.new_bank), which the kernels write."""

    bank: np.ndarray
    law_ws: LawWorkspace
    origin: np.ndarray  # frames.origin_array
    heading: np.ndarray  # [previous unwrapped heading], NaN before the first tick
    law_args: tuple  # everything law_step takes after (k, with_sync, leader)
    stages: list[int] | None  # the table's stage per row, as Python ints
    q: np.ndarray = field(init=False)
    eta: np.ndarray = field(init=False)
    q_d: np.ndarray = field(init=False)
    eta_d: np.ndarray = field(init=False)
    eta_dot_d: np.ndarray = field(init=False)
    u_sync: np.ndarray = field(init=False)
    tau_sat: np.ndarray = field(init=False)
    wheel: np.ndarray = field(init=False)
    accel: np.ndarray = field(init=False)  # a leader's predicted eta_dot (eq. 13 under tau_sat)

    def __post_init__(self) -> None:
        b, n = self.bank, self.law_ws.n
        self.q, self.eta = b[B_Q, :n], b[B_ETA, : n - 1]
        self.q_d, self.eta_d, self.eta_dot_d = b[B_Q_D, :n], b[B_ETA_D, : n - 1], b[B_ETA_DOT_D, : n - 1]
        self.u_sync, self.tau_sat = b[B_U_SYNC, : n - 1], b[B_TAU_SAT, : n - 1]
        self.wheel, self.accel = b[B_WHEEL, :4], b[B_ACCEL, : n - 1]


class GroupController:
    """Runs the plan's control step tick by tick and logs every tick (into arrays from `alloc`).

    The step's arithmetic is compiled (`laws.law_step`, `laws.coupling_step`,
    `frames.measurement_to_world`); the tick below is the order in which it runs.
    """

    def __init__(self, plan: GroupPlan, alloc=np.full):
        self.plan = plan
        self.log = RunLog.for_plan(plan, alloc)
        self._scratch = []
        for r, log in zip(plan.robots, self.log.robots, strict=True):
            n = r.n
            chain = ChainArrays.from_model(r.model)  # ValueError: a tree the kernels do not handle
            ks = Scratch(n)
            bank = new_bank(n)
            law_args = (
                *chain.args(), ks.E, ks.p, ks.force, ks.cm, ks.ch, ks.cI, ks.Dbar, ks.chol, ks.bias, ks.rhs, ks.zero,
                np.ascontiguousarray(r.model.P_inv), r.gains.k, r.gains.kp, np.ascontiguousarray(r.limits_nm), bank,
                log.q, log.eta, log.q_d, log.eta_d, log.eta_dot_d, log.e_q, log.e_eta, log.e_r,
                log.tau_law, log.tau_red, log.clamped,
            )  # fmt: skip
            self._scratch.append(
                _RobotScratch(
                    bank=bank,
                    law_ws=LawWorkspace(n, bank),
                    origin=origin_array(r.origin),
                    heading=np.array([np.nan]),
                    law_args=law_args,
                    stages=None if r.table is None else [int(x) for x in r.table.stage],
                )
            )
        self._leader = [i in plan.leaders for i in range(len(plan.robots))]
        self._warm_up()
        self.estimator = GroupEstimator.for_plan(plan)  # issue 12; None unless the scenario asks
        # ns spent in the last tick on: frame transform, references, laws (+ couplings, saturation, split, log)
        self.phase_ns = [0, 0, 0]

    def _warm_up(self) -> None:
        """Load (or compile) the kernels' machine code now, not on a real-time run's first tick: each
        kernel once, on throwaway arrays of the types the tick passes (scratch and log untouched)."""
        for r, s in zip(self.plan.robots, self._scratch, strict=True):
            n = r.n
            bank = new_bank(n)
            bank[B_Q, :n] = 1.0  # a finite state: no LAW_NON_FINITE exit before the dynamics
            heading = np.array([np.nan])
            measurement_to_world(np.zeros(5 + 2 * (n - 3)), s.origin, heading, bank[B_Q, :n], bank[B_ETA, : n - 1])
            log_args = tuple(np.zeros((1,) + a.shape[1:], dtype=a.dtype) for a in s.law_args[-11:])
            law_args = (*s.law_args[:-12], bank, *log_args)
            law_step(0, True, True, *law_args)
            for edge in r.edges:
                st = edge.f.stage(0.0)
                eps = np.zeros((1, len(r.edges), n))
                coupling_step(bank, st.W_q, st.centre, st.offset, edge.C, bank[B_Q_D, :n], 0.0, eps, 0, 0)

    def commands(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(wheel torques [4], arm torques [n_m], tau_red [n-1]) computed for robot i by the last tick."""
        s = self._scratch[i]
        return s.wheel, s.tau_sat[2:], s.tau_sat

    def tick(self, k: int, measurements: list[np.ndarray]) -> None:
        """One control step at t_k = k T from each robot's measurement (`mmr_model.measurement`).

        Raises GroupFault (after logging nothing for this tick) if any robot's command is not finite.
        """
        plan = self.plan
        t = k * plan.period_s
        clock = time.perf_counter_ns
        t_start = clock()
        ref_ns = 0
        if self.estimator is not None:  # issue 12: filtered / observed / delay-predicted measurements
            measurements = self.estimator.update(k, measurements, self.commands)
        for i, r in enumerate(plan.robots):  # eq. 46 for everyone first: couplings need all q
            s = self._scratch[i]
            if not measurement_to_world(measurements[i], s.origin, s.heading, s.q, s.eta):
                raise GroupFault(r.robot_id, "non-finite measurement")
        t_frames = clock()
        for i in plan.order:
            r, s = plan.robots[i], self._scratch[i]
            t_ref = clock()
            if r.table is not None:
                row = min(k, len(s.stages) - 1)
                s.q_d[:] = r.table.q_d[row]
                s.eta_d[:] = r.table.eta_d[row]
                s.eta_dot_d[:] = r.table.eta_dot_d[row]
                stage = s.stages[row]
            else:
                lead = self._scratch[r.follow.leader]
                r.follow.f.apply_q(t, lead.q, s.q_d)  # eq. 52 / 56 from the leader's actual state
                r.follow.f.apply_eta(t, lead.eta, s.eta_d)
                # The leader's acceleration, predicted by the model under the torque just sent to it.
                r.follow.f.apply_eta(t, lead.accel, s.eta_dot_d)
                stage = r.follow.f.stages.index(r.follow.f.stage(t))
            ref_ns += clock() - t_ref
            log = self.log.robots[i]
            if r.edges:
                s.u_sync[:] = 0.0
                e_theta = wrap_angle(s.q_d[2] - s.q[2])  # eq. 45's Lambda uses robot i's own e_theta
                for e_i, edge in enumerate(r.edges):
                    st = edge.f.stage(t)
                    q_j = self._scratch[edge.neighbour].q
                    coupling_step(s.bank, st.W_q, st.centre, st.offset, edge.C, q_j, e_theta, log.eps, k, e_i)
            bits = law_step(k, bool(r.edges), self._leader[i], *s.law_args)  # eq. 28 / 44, saturation, eq. 47
            if bits & LAW_NON_FINITE:
                raise GroupFault(r.robot_id, f"non-finite torque in tau_red: {s.law_ws.tau_red.tolist()}")
            log.stage[k] = stage
        self.log.ticks_done = max(self.log.ticks_done, k + 1)
        t_end = clock()
        self.phase_ns = [t_frames - t_start, ref_ns, t_end - t_frames - ref_ns]


_ROW_BY_ROW = 4  # fill_derived: up to this many rows, the scalar functions (cheaper for a few rows)


def fill_derived(plan: GroupPlan, log: RunLog, stop: int | None = None) -> None:
    """Rows up to `stop` (default: every tick done) of what only the log needs: EE poses (eq. 17)
    and the values of conditions (39)-(40). Rows already filled are not computed again.

    Computed from the logged q, q_d, eta_d, e_r and e_eta, so it equals what the tick would have
    written; kept off the tick, where nothing in the command depends on it.
    """
    start = log.derived_done
    stop = log.ticks_done if stop is None else stop
    if stop <= start:
        return
    for r, rl in zip(plan.robots, log.robots, strict=True):
        kin = r.model.kin
        if stop - start <= _ROW_BY_ROW:
            # A trace worker follows a real-time run one row at a time, where the array passes cost
            # ~7x the scalar functions they are tested against (test_kinematics, test_laws).
            for j in range(start, stop):
                rl.ee[j] = ee_pose(kin, rl.q[j])[:3]
                rl.ee_d[j] = ee_pose(kin, rl.q_d[j])[:3]
                rl.stability[j] = stability_values(r.gains, float(rl.eta_d[j, 0]), rl.e_r[j], rl.e_eta[j])
            continue
        rows = slice(start, stop)
        rl.ee[rows] = ee_positions(kin, rl.q[rows])
        rl.ee_d[rows] = ee_positions(kin, rl.q_d[rows])
        rl.stability[rows] = stability_rows(r.gains, rl.eta_d[rows, 0], rl.e_r[rows], rl.e_eta[rows])
    # Only after the rows are written: a reader in another thread may recompute a row, never skip one.
    log.derived_done = max(log.derived_done, stop)
