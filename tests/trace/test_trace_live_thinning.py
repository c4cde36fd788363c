"""A live view's thinning at the source (issue 15): what the server hands the trace worker with
`--live` and no trace file, and what the worker then writes. No wall clock: the loop's time
stamps come from the in-process lockstep run (tests/trace/lockstep.py), a synthetic clock.
"""

from __future__ import annotations

import os
import struct
import tomllib
from types import SimpleNamespace

import numpy as np

from mmr_server.plan import build_plan
from mmr_server.scenario import parse_scenario
from mmr_server.trace_worker import _FRAME, _HDR, _TICK, TraceWorker
from mmr_server.tracing import RunRecorder
from mmr_trace import schemas as S
from mmr_trace.live import RateGate

from .lockstep import SCENARIOS, run_lockstep

TICK_NS = 2_800_000


def test_rate_gate_lets_through_one_message_per_gap_by_the_messages_own_stamps():
    gate = RateGate(60.0)
    assert gate.min_gap_ns == 16_666_667
    t = [k * TICK_NS for k in range(360)]
    passed = [k for k, t_ns in enumerate(t) if gate.due(t_ns)]
    # 2.8 ms ticks: the first tick at or past 16.67 ms after the last one let through is every 6th.
    assert passed == list(range(0, 360, 6))
    # Keys are independent; a stamp going backwards (another run) passes and restarts the gap.
    assert gate.due(0, key="other") and not gate.due(TICK_NS, key="other")
    assert gate.due(5 * TICK_NS) and not gate.due(6 * TICK_NS) and gate.due(5 * TICK_NS + 16_666_667)
    # Jittered stamps: never two within the gap, and never a gap of a whole tick more than needed.
    rng = np.random.default_rng(1)
    jit = np.cumsum(rng.normal(TICK_NS, 300_000, 2000)).astype(np.int64)
    g = RateGate(60.0)
    out = np.array([t_ns for t_ns in jit if g.due(int(t_ns))])
    gaps = np.diff(out)
    assert gaps.min() >= 16_666_667 and gaps.max() < 16_666_667 + 2 * TICK_NS
    # rate 0: no thinning.
    z = RateGate(0)
    assert all(z.due(0) for _ in range(5))


def _handle(*, live_only: bool) -> tuple[TraceWorker, int]:
    """A TraceWorker whose 'process' is a pipe we read: what the loop would hand the worker."""
    r, w = os.pipe()
    proc = SimpleNamespace(stdin=os.fdopen(w, "wb", buffering=0))
    gate = RateGate(60.0) if live_only else None
    return TraceWorker(proc, arena=None, realtime=False, tick_gate=gate), r


def _records(r: int) -> list[tuple[bytes, bytes]]:
    data = b""
    while chunk := os.read(r, 1 << 16):
        data += chunk
    out, off = [], 0
    while off < len(data):
        kind, n = _HDR.unpack_from(data, off)
        off += _HDR.size
        out.append((kind, data[off : off + n]))
        off += n
    return out


def _feed(handle: TraceWorker, n_ticks: int) -> None:
    """What ServerCore does with a recorder: frames if it wants them, a tick if it is due."""
    for k in range(n_ticks):
        t_ns = 5_000_000_000 + k * TICK_NS
        if handle.wants_frames:
            handle.frame("A", "rx", t_ns, b"\x00\x00\x00\x01s")
            handle.frame("A", "tx", t_ns + 1000, b"\x00\x00\x00\x01c")
        if handle.tick_due is None or handle.tick_due(t_ns + 2000):
            handle.tick(k, t_ns + 2000, (0.0028, 0.002, 1e-5, 1e-5, 1e-4, 1e-5))
    handle.event(5_000_000_000, "info", "A", "X", "an event")
    handle._proc.stdin.close()


def test_a_live_only_handle_sends_no_frames_and_one_tick_per_viewer_frame():
    handle, r = _handle(live_only=True)
    _feed(handle, 360)
    recs = _records(r)
    kinds = [k for k, _ in recs]
    assert b"F" not in kinds and kinds.count(b"E") == 1  # events are never thinned
    ks = [_TICK.unpack_from(body)[0] for kind, body in recs if kind == b"T"]
    assert ks == list(range(0, 360, 6))
    assert not handle.wants_frames and handle.not_sent == {"tick": 300}
    assert handle.dropped == {"frame": 0, "tick": 0, "event": 0}


def test_with_a_trace_file_the_handle_sends_every_frame_and_tick():
    handle, r = _handle(live_only=False)
    _feed(handle, 50)
    recs = _records(r)
    frames = [body for kind, body in recs if kind == b"F"]
    assert len(frames) == 100 and _FRAME.unpack_from(frames[0])[1] == 5_000_000_000
    ks = [_TICK.unpack_from(body)[0] for kind, body in recs if kind == b"T"]
    assert ks == list(range(50))
    timing = struct.unpack_from(">6d", [b for k, b in recs if k == b"T"][0], _TICK.size)
    assert timing[0] == 0.0028


class _Collect:
    """The writer interface RunRecorder uses, keeping what it is given."""

    def __init__(self):
        self.json: list[tuple[str, int, dict]] = []
        self.events: list[tuple[int, str, str]] = []

    def declare_json(self, topic, schema, *, metadata=None):
        pass

    def add_metadata(self, name, data):
        pass

    emit_metadata = add_metadata

    def emit_json(self, topic, log_time_ns, obj, *, sequence=None, kind="json"):
        self.json.append((topic, log_time_ns, obj))

    def emit_event(self, log_time_ns, level, robot_id, code, text):
        self.events.append((log_time_ns, robot_id, f"{code}: {text}"))

    def frame(self, *a):
        pass

    event = frame

    def defer(self, kind, fn, args=()):
        fn(*args)
        return True

    defer_blocking = defer

    def kick(self):
        pass

    yield_point = kick

    def close(self):
        return {}


class _Thinned:
    """The loop's side of a live-only run: ticks through the handle's gate to the recorder."""

    def __init__(self, rec: RunRecorder):
        self.rec, self.gate = rec, RateGate(60.0)

    def frame(self, *a):
        pass

    def event(self, *a):
        pass

    def tick(self, k, t_ns, timing):
        if self.gate.due(t_ns):
            self.rec.tick(k, t_ns, timing)


def _short_stages_plan(youbot):
    """sync_box with its four stages squeezed into the first 0.9 s: stage changes in a short run."""
    path = SCENARIOS / "sync_box.toml"
    data = tomllib.loads(path.read_text())
    data["duration_s"] = 1.2
    data["robots"][0]["reference"]["stage_end_s"] = [0.3, 0.6, 0.9, 60.0]
    return build_plan(parse_scenario(data, source=str(path)), models={"youbot": youbot})


def test_without_backfill_only_the_handed_ticks_are_written_and_stage_events_keep_their_tick(youbot):
    plan = _short_stages_plan(youbot)
    n = plan.n_ticks
    full, thin = _Collect(), _Collect()
    recs = {}

    def make_full(log):
        recs["full"] = RunRecorder(full, plan, log)
        return recs["full"]

    def make_thin(log):
        recs["thin"] = RunRecorder(thin, plan, log, backfill=False)
        return _Thinned(recs["thin"])

    run_full = run_lockstep(plan, n, make_full)
    run_thin = run_lockstep(plan, n, make_thin)  # same seed: the same run
    recs["full"].close({"ok": True})
    stats = recs["thin"].close({"ok": True})
    np.testing.assert_array_equal(run_full.log.robots[0].q[:n], run_thin.log.robots[0].q[:n])

    ctrl = S.robot_topic("A", "control")
    full_rows = {o["k"]: (t, o) for topic, t, o in full.json if topic == ctrl}
    thin_rows = [(t, o) for topic, t, o in thin.json if topic == ctrl]
    assert len(full_rows) == n
    # One row per handed tick (each 6th of the jittered lockstep clock), none backfilled.
    assert 0.12 * n < len(thin_rows) < 0.2 * n and stats["ticks_backfilled"] == 0
    assert stats["ticks_recorded"] == len(thin_rows)
    assert np.diff([t for t, _ in thin_rows]).min() >= 16_666_667
    for t, o in thin_rows:  # the same messages as the full recording's, derived values included
        assert full_rows[o["k"]] == (t, o)
    # The stage changes: the same events, at the tick the stage changed, not at the next row shown.
    stage_full = [e for e in full.events if "STAGE" in e[2]]
    stage_thin = [e for e in thin.events if "STAGE" in e[2]]
    assert len(stage_full) >= 3
    assert [e[1:] for e in stage_thin] == [e[1:] for e in stage_full]  # robot, "from t = ..." text
    # Log time: the shown row's stamp minus whole periods back to the change (the loop's jitter of
    # the two ticks apart, ~15 us each in this run), not up to 6 periods late.
    for (t_thin, _, _), (t_full, _, _) in zip(stage_thin, stage_full, strict=True):
        assert abs(t_thin - t_full) < 200_000
    # The summary still goes out.
    assert any(topic == S.SUMMARY_TOPIC for topic, _, _ in thin.json)
