"""The server's side of tracing: turns the control loop's RunLog rows into the trace's derived channels.

`RunRecorder` sits between the control loop and an `mmr_trace.TraceWriter`. On the loop's thread it
only enqueues: `frame` is the writer's own method, and `tick(k, t_ns, timing)` puts one small tuple on
the writer's queue. The writer thread then reads row k of the RunLog arrays itself (rows are complete
before `tick(k)` is called and never rewritten) and writes, per robot, its joint states, its control
row (references, errors, torques, coupling errors, stability values), the poses as
foxglove.FrameTransforms, and the loop's timing.

Because the rows stay in the RunLog, a tick record dropped from a full queue loses only that tick's
timing: the next tick that gets through (or `close`) writes the rows it skipped ("backfilled").
With `backfill=False` (a live view without a trace file, fed one tick per viewer frame) only the
ticks handed over are written; a reference stage change between two of them is still reported at
the tick it happened.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mmr_model import forward_kinematics, q_dot
from mmr_trace import TraceWriter
from mmr_trace import schemas as S
from mmr_trace.scene import quaternion_of
from mmr_trace.writer import round_significant, stamp

from .group import RunLog, fill_derived
from .plan import GroupPlan

__all__ = ["RunRecorder", "TIMING_FIELDS", "coordinate_names"]

_DIGITS = 10
_CONTROL_FIELDS = S.CONTROL_ARRAY_FIELDS

#: The loop's timing tuple, in order (seconds).
TIMING_FIELDS = ("period_s", "slack_s", "decode_s", "reference_s", "control_s", "encode_s")


def coordinate_names(arm_joint_names: list[str]) -> tuple[list[str], list[str], list[str]]:
    """Names of q (n), eta (n-1) and tau_red (n-1) for an arm with these joints."""
    q = ["x", "y", "theta", *arm_joint_names]
    eta = ["v", "theta_dot", *[f"{j}_dot" for j in arm_joint_names]]
    tau = ["tau_d", "tau_i", *[f"tau_{i + 1}" for i in range(len(arm_joint_names))]]
    return q, eta, tau


def _quat_yaw(theta: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": round(math.sin(theta / 2), 9), "w": round(math.cos(theta / 2), 9)}


def _transform(ts: dict[str, int], child: str, xyz, rot: dict[str, float]) -> dict[str, Any]:
    return {
        "timestamp": ts,
        "parent_frame_id": "world",
        "child_frame_id": child,
        "translation": {"x": round(float(xyz[0]), 9), "y": round(float(xyz[1]), 9), "z": round(float(xyz[2]), 9)},
        "rotation": rot,
    }


class _Robot:
    """What the writer thread needs per robot, resolved once."""

    def __init__(self, plan: GroupPlan, i: int, log: RunLog):
        r = plan.robots[i]
        self.id = r.robot_id
        self.model = r.model
        self.kin = r.model.kin
        self.log = log.robots[i]
        arm = [j.name for j in r.model.desc.arm]
        self.q_names, self.eta_names, self.tau_names = coordinate_names(arm)
        self.joint_names = ["base_x", "base_y", "base_theta", *arm]
        self.neighbours = [plan.robots[e.neighbour].robot_id for e in r.edges]
        self.control_topic = S.robot_topic(self.id, "control")
        self.joint_topic = S.robot_topic(self.id, "joint_states")
        self.stage = None
        L, n = self.log, r.n
        # One flat buffer per robot: the row's arrays are copied in with one concatenate, rounded with
        # one call, turned into one list and sliced. Ten significant digits (relative error 5e-11)
        # make the JSON 40% smaller and a third faster to encode than 17-digit floats, and keep the
        # small values (coupling errors, ||e_beta|| ~ 1e-8) exact enough to plot; the wire frames
        # stay bit-exact.
        self._sources = [
            ("q", L.q),
            ("eta", L.eta),
            ("q_d", L.q_d),
            ("eta_d", L.eta_d),
            ("eta_dot_d", L.eta_dot_d),
            ("e_q", L.e_q),
            ("e_eta", L.e_eta),
            ("e_r", L.e_r),
            ("tau_law", L.tau_law),
            ("tau_red", L.tau_red),
            ("ee", L.ee),
            ("ee_d", L.ee_d),
            ("stability", L.stability),
        ] + [(f"eps.{nb}", L.eps[:, e]) for e, nb in enumerate(self.neighbours)]
        self._extra = [("q_dot", n), ("effort", n)]
        slices, off = [], 0
        for name, arr in self._sources:
            slices.append((name, off, off + arr.shape[1]))
            off += arr.shape[1]
        for name, width in self._extra:
            slices.append((name, off, off + width))
            off += width
        self._slices = slices
        self._buf = np.empty(off)
        self._qdot = np.empty(n)
        self._effort = np.empty(n)
        self._R, self._L = r.model.R, r.model.L

    def row(self, j: int) -> dict[str, list]:
        """Row j as lists of floats with 10 significant digits (None for NaN/inf), by field name."""
        L = self.log
        q, eta, tau = L.q[j], L.eta[j], L.tau_red[j]
        q_dot(q, eta, self._qdot)
        # tau = B(q) tau_red (eqs. 11-12): F_x, F_y, tau_c, then the arm torques as they are.
        e = self._effort
        push = (tau[0] + tau[1]) / self._R
        e[0], e[1], e[2] = math.cos(q[2]) * push, math.sin(q[2]) * push, self._L * (tau[0] - tau[1]) / self._R
        e[3:] = tau[2:]
        np.concatenate([a[j] for _, a in self._sources] + [self._qdot, e], out=self._buf)
        rounded = round_significant(self._buf, _DIGITS)
        flat = rounded.tolist()
        if not np.isfinite(rounded).all():
            flat = [x if x - x == 0.0 else None for x in flat]
        return {name: flat[a:b] for name, a, b in self._slices}

    def describe(self, plan: GroupPlan, i: int) -> dict[str, Any]:
        r = plan.robots[i]
        return {
            "id": self.id,
            "n": r.n,
            "n_m": r.model.n_m,
            "q_names": self.q_names,
            "eta_names": self.eta_names,
            "tau_names": self.tau_names,
            "joint_names": self.joint_names,
            "model_hash": r.model.model_hash,
            "limits_nm": r.limits_nm.tolist(),
            "origin": {"x_m": r.origin.x_m, "y_m": r.origin.y_m, "theta_rad": r.origin.theta_rad},
            "gains": {"k": r.gains.k.tolist(), "kp": r.gains.kp.tolist()},
            "leader": plan.robots[r.follow.leader].robot_id if r.follow is not None else None,
            "edges": [{"neighbour": plan.robots[e.neighbour].robot_id, "C": e.C.tolist()} for e in r.edges],
            "control_topic": self.control_topic,
            "joint_topic": self.joint_topic,
        }


class RunRecorder:
    """Feeds one run into a TraceWriter: frames and events as they come, derived channels per tick.

    Loop-thread methods: `frame`, `tick`, `event` (non-blocking). `close(summary)` waits for the
    writer and returns its counts plus this recorder's.
    """

    def __init__(self, writer: TraceWriter, plan: GroupPlan, log: RunLog, *, close_writer: bool = True,
                 backfill: bool = True):
        if tuple(r.robot_id for r in plan.robots) != tuple(log.robot_ids):
            raise ValueError("plan and log name different robots")
        self.writer = writer
        self.plan = plan
        self.log = log
        self._close_writer = close_writer
        self._backfill = backfill
        self._period_ns = plan.period_ns
        self._robots = [_Robot(plan, i, log) for i in range(len(plan.robots))]
        # Loop-thread fast paths: the writer's own bound methods, no extra call layer.
        self.frame = writer.frame
        self.event = writer.event
        self._defer = writer.defer
        self._kick = writer.kick
        self._on_tick_fn = self._on_tick
        # Writer-thread state.
        self._next = 0  # next row to write
        self._prev = -1  # last row written
        self._last_t_ns: int | None = None
        self._last_k = -1
        self._closed = False
        self.emitted = 0
        self.backfilled = 0
        self.timing_records = 0
        for rb in self._robots:
            meta = {"robot_id": rb.id}
            writer.declare_json(rb.control_topic, S.CONTROL_TICK, metadata=meta)
            writer.declare_json(rb.joint_topic, S.JOINT_STATE, metadata=meta)
        sc = plan.scenario
        coupled = any(r.edges or r.follow is not None for r in plan.robots)
        writer.add_metadata(
            S.META_RUN,
            {
                "scenario": plan.name,
                "description": sc.description or "",
                "scenario_path": sc.source_path or "",
                "kind": "sync" if coupled else "tracking",
                "period_s": repr(plan.period_s),
                "period_ns": str(self._period_ns),
                "n_ticks": str(plan.n_ticks),
                "duration_s": repr(sc.duration_s),
                "robots": [rb.describe(plan, i) for i, rb in enumerate(self._robots)],
                "order": [plan.robots[i].robot_id for i in plan.order],
                "criteria": [c.model_dump(mode="json") for c in sc.criteria],
                "warnings": list(plan.warnings),
                "timing_fields": list(TIMING_FIELDS),
            },
        )

    # ------------------------------------------------------------------ loop thread
    # `frame` and `event` below document the interface; __init__ replaces them on the instance with
    # the writer's own bound methods, which saves the loop one Python call per frame.

    def frame(self, robot_id: str, direction: str, capture_ns: int, data: bytes) -> None:
        """A frame (prefix + body) as received ("rx") or sent ("tx"); see TraceWriter.frame."""
        self.writer.frame(robot_id, direction, capture_ns, data)

    def event(self, log_time_ns: int, level: int | str, robot_id: str | None, code: str, text: str) -> None:
        """An event or fault on /log; see TraceWriter.event."""
        self.writer.event(log_time_ns, level, robot_id, code, text)

    def tick(self, k: int, t_ns: int, timing: tuple[float, ...]) -> None:
        """Row k of the RunLog is complete; `timing` is the loop's (period, slack, phases) tuple.

        Call it when the tick's commands are sent: it also wakes the writer, whose work then falls
        in the time the loop spends waiting for the next states.
        """
        self._defer("tick", self._on_tick_fn, (k, t_ns, timing))
        self._kick()

    def close(self, summary: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write any rows not yet written, the summary, and close the writer (unless told not to).

        Safe to call twice; the second call only returns the counts.
        """
        if not self._closed:
            self._closed = True
            self.writer.defer_blocking("finish", self._finish, (summary,))
        out = dict(self.writer.close()) if self._close_writer else {}
        out.update(
            {
                "ticks_recorded": self.emitted,
                "ticks_backfilled": self.backfilled,
                "timing_records": self.timing_records,
            }
        )
        return out

    # ------------------------------------------------------------------ writer thread

    def _on_tick(self, k: int, t_ns: int, timing: tuple[float, ...]) -> None:
        if k >= self._next:
            period = self._period_ns
            for j in range(self._next, k) if self._backfill else ():
                self.backfilled += self._rows(j, t_ns - (k - j) * period)
            self._rows(k, t_ns)
            self._next = k + 1
            self._last_k, self._last_t_ns = k, t_ns
        w = self.writer
        msg: dict[str, Any] = {"timestamp": stamp(t_ns), "k": k}
        for name, v in zip(TIMING_FIELDS, timing, strict=False):
            msg[name] = float(v)
        if len(timing) > len(TIMING_FIELDS):
            msg["extra"] = [float(v) for v in timing[len(TIMING_FIELDS) :]]
        slack = msg.get("slack_s")
        msg["late"] = bool(slack is not None and slack < 0.0)
        w.emit_json(S.TIMING_TOPIC, t_ns, msg, sequence=k)
        self.timing_records += 1

    def _finish(self, summary: dict[str, Any] | None) -> None:
        done = self.log.ticks_done
        base_k, base_t = self._last_k, self._last_t_ns
        if base_t is None:
            base_k, base_t = -1, 0
        for j in range(self._next, done) if self._backfill else ():
            self.backfilled += self._rows(j, base_t + (j - base_k) * self._period_ns)
        self._next = max(self._next, done)
        if summary is not None:
            t = base_t + max(0, done - 1 - base_k) * self._period_ns
            self.writer.emit_json(S.SUMMARY_TOPIC, t, summary)
            self.writer.emit_metadata(S.META_SUMMARY, {"summary": summary})

    def _rows(self, j: int, t_ns: int) -> bool:
        """Emit row j's derived messages; False if the row was never written."""
        # A real-time run skips deadlines it cannot meet: those rows were never written (stage -1,
        # NaN) and there is nothing to record for them.
        if self._robots[0].log.stage[j] < 0:
            return False
        if not self._backfill:
            # fill_derived computes the rows from log.derived_done on (this process's count): the
            # rows between two handed-over ticks are never written here, so none computed either.
            self.log.derived_done = max(self.log.derived_done, j)
        fill_derived(self.plan, self.log, j + 1)
        prev, self._prev = self._prev, j
        w = self.writer
        ts = stamp(t_ns)
        t_s = round(j * self.plan.period_s, 9)
        transforms = []
        for rb in self._robots:
            v = rb.row(j)
            stage = int(rb.log.stage[j])
            ee, ee_d = v["ee"], v["ee_d"]
            w.emit_json(
                rb.joint_topic,
                t_ns,
                {
                    "timestamp": ts,
                    "name": rb.joint_names,
                    "position": v["q"],
                    "velocity": v["q_dot"],
                    "effort": v["effort"],
                },
                sequence=j,
            )
            w.yield_point()
            w.emit_json(
                rb.control_topic,
                t_ns,
                {
                    "timestamp": ts,
                    "k": j,
                    "t_s": t_s,
                    "stage": stage,
                    "clamped": bool(rb.log.clamped[j]),
                    **{name: v[name] for name in _CONTROL_FIELDS},
                    "ee_error_m": round(math.dist(ee, ee_d), 12) if None not in ee and None not in ee_d else None,
                    "eps": {nb: v[f"eps.{nb}"] for nb in rb.neighbours},
                    "lhs39": v["stability"][0],
                    "e_beta": v["stability"][1],
                    "bound40": v["stability"][2],
                },
                sequence=j,
            )
            if stage != rb.stage:
                if rb.stage is not None:
                    # Rows skipped since the last one written (backfill off): the first of this stage.
                    other = np.flatnonzero(rb.log.stage[prev + 1 : j + 1] != stage)
                    j0 = prev + 2 + int(other[-1]) if other.size else prev + 1
                    t0_s = round(j0 * self.plan.period_s, 9)
                    w.emit_event(t_ns - (j - j0) * self._period_ns, "info", rb.id, "STAGE",
                                 f"reference stage {stage} from t = {t0_s:.4f} s")
                rb.stage = stage
            w.yield_point()
            q, q_d = rb.log.q[j], rb.log.q_d[j]
            pos, rot = forward_kinematics(rb.kin, q)
            pos_d, rot_d = forward_kinematics(rb.kin, q_d)
            transforms += [
                _transform(ts, f"{rb.id}/base", (q[0], q[1], 0.0), _quat_yaw(q[2])),
                _transform(ts, f"{rb.id}/base_desired", (q_d[0], q_d[1], 0.0), _quat_yaw(q_d[2])),
                _transform(ts, f"{rb.id}/ee", pos, quaternion_of(rot)),
                _transform(ts, f"{rb.id}/ee_desired", pos_d, quaternion_of(rot_d)),
            ]
        w.emit_json(S.TF_TOPIC, t_ns, {"transforms": transforms}, sequence=j)
        self.emitted += 1
        return True
