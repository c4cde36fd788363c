"""TraceWriter on its own: drops when the queue is full, errors that do not end the trace, options."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import protocol
from mmr_server.tracing import RunRecorder
from mmr_trace import TraceError, TraceWriter, open_trace
from mmr_trace import schemas as S
from mmr_trace.analysis import load_series, wire_frames
from mmr_trace.writer import round_significant

from .lockstep import run_lockstep


def _state(seq: int) -> bytes:
    return protocol.encode_message(
        protocol.State(
            seq=seq,
            stamp_ns=seq * 2_800_000,
            applied_command_seq=seq - 1,
            flags=0,
            x_m_m=0.5 * seq,
            y_m_m=0.0,
            theta_m_rad=0.0,
            v_mps=0.0,
            theta_dot_m_radps=0.0,
            q_rad=[0.1] * 5,
            qd_radps=[0.0] * 5,
        )
    )


class _Gate:
    """A deferred call that holds the writer thread until released: a writer slower than its callers."""

    def __init__(self, w: TraceWriter):
        self.entered, self.release = threading.Event(), threading.Event()
        w.defer("gate", self._hold)
        assert self.entered.wait(600)  # hang guards only: the test releases the gate itself

    def _hold(self) -> None:
        self.entered.set()
        self.release.wait(600)


def test_a_full_queue_drops_and_counts_without_blocking(tmp_path):
    path = tmp_path / "drops.mcap"
    w = TraceWriter(path, metadata={"role": "test"}, queue_size=4)
    w.kick()
    gate = _Gate(w)  # the writer is now stuck inside a call, the queue is empty
    for k in range(100):
        w.frame("A", "rx", 1000 + k, _state(k))
    for k in range(10):
        w.json("/custom", 2000 + k, {"k": k})
    for k in range(5):
        w.event(3000 + k, "warning", "A", "TEST", f"event {k}")
    assert not w.defer("tick", print)
    assert w.dropped == 96 + 10 + 5 + 1
    gate.release.set()
    r = w.close()
    assert r["written"]["frame"] == 4 and r["dropped"] == {"frame": 96, "json": 10, "event": 5, "tick": 1}
    assert r["dropped_total"] == 112
    trace = open_trace(path)
    assert not trace.truncated
    assert trace.end["dropped"] == {"frame": 96, "json": 10, "event": 5, "tick": 1}
    assert trace.drops() == {"dropped": r["dropped"], "dropped_total": 112, "final": True}
    last = list(trace.json_messages(S.STATS_TOPIC))[-1][1]
    assert last["final"] and last["dropped_total"] == 112
    # The four that got in are the first four, intact.
    frames = [f.frame for f in wire_frames(trace)]
    assert frames == [_state(k) for k in range(4)]


def test_calls_after_close_are_dropped_not_raised(tmp_path):
    w = TraceWriter(tmp_path / "closed.mcap", metadata={})
    w.close()
    w.frame("A", "tx", 1, _state(0))
    w.event(1, "info", None, "X", "late")
    assert w.dropped == 2
    assert w.close() is w.close()  # idempotent


def test_bad_direction_is_a_programming_error(tmp_path):
    with TraceWriter(tmp_path / "dir.mcap", metadata={}) as w:
        with pytest.raises(ValueError, match="direction"):
            w.frame("A", "in", 1, _state(0))


def test_buffers_are_copied_and_non_frames_kept_verbatim(tmp_path):
    path = tmp_path / "raw.mcap"
    buf = bytearray(_state(7))
    w = TraceWriter(path, metadata={})
    w.frame("A", "rx", 10, buf)
    buf[:] = b"\x00" * len(buf)  # the caller reuses its buffer
    w.frame("A", "rx", 20, b"\x00\x00\x00\x09\x91")  # prefix says 9, body has 1 byte
    w.frame("A", "rx", 30, b"garbage")
    r = w.close()
    assert r["written"] == {"frame": 1, "frame_unframed": 2}
    frames = list(wire_frames(open_trace(path)))
    assert frames[0].frame == _state(7) and frames[0].message.seq == 7
    assert [f.unframed for f in frames] == [False, True, True]
    assert frames[1].frame == b"\x00\x00\x00\x09\x91" and frames[2].frame == b"garbage"
    assert frames[1].type == "unframed"


def test_a_failing_deferred_call_is_counted_and_the_trace_goes_on(tmp_path):
    path = tmp_path / "err.mcap"
    w = TraceWriter(path, metadata={})

    def boom() -> None:
        raise RuntimeError("kaboom")

    w.defer("tick", boom)
    w.frame("A", "rx", 5, _state(1))
    r = w.close()
    assert r["errors"] == 1 and "kaboom" in r["error_messages"][0]
    assert r["written"]["frame"] == 1
    assert open_trace(path).end["errors"] == "1"


def test_undecodable_frames_are_kept_and_reported(tmp_path):
    path = tmp_path / "bad.mcap"
    body = bytes([0x92, 0x20, 0xC0])  # a State with a nil seq
    with TraceWriter(path, metadata={}) as w:
        w.frame("A", "rx", 1, len(body).to_bytes(4, "big") + body)
    (f,) = wire_frames(open_trace(path))
    assert f.message is None and f.error and f.frame[4:] == body


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_compression_reads_back(tmp_path, compression):
    path = tmp_path / f"{compression}.mcap"
    with TraceWriter(path, metadata={}, compression=compression, chunk_size=2000) as w:
        for k in range(200):
            w.frame("A", "tx", k, _state(k))
    trace = open_trace(path)
    assert trace.compression == {compression} and trace.chunks > 1
    assert [f.frame for f in wire_frames(trace)] == [_state(k) for k in range(200)]


def test_unknown_compression_and_unwritable_path_fail_on_the_callers_thread(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        TraceWriter(tmp_path / "x.mcap", metadata={}, compression="brotli")
    with pytest.raises(OSError):
        TraceWriter(tmp_path / "no" / "such" / "dir.mcap", metadata={})


def test_metadata_values_become_strings_or_json(tmp_path):
    path = tmp_path / "meta.mcap"
    with TraceWriter(path, metadata={"robots": ["A", "B"], "period_s": 0.0028, "role": "robot", "format": "x"}) as w:
        w.add_metadata("extra", {"n": 3, "arr": np.arange(3)})
    trace = open_trace(path)
    assert trace.session["robots"] == '["A","B"]' and trace.session["period_s"] == "0.0028"
    assert trace.session["format"] == S.TRACE_FORMAT  # the caller cannot override the format
    assert trace.metadata["extra"] == {"n": "3", "arr": "[0,1,2]"}


def test_nan_and_inf_become_null(tmp_path):
    path = tmp_path / "nan.mcap"
    with TraceWriter(path, metadata={}) as w:
        w.json("/x", 1, {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64(2.5)})
    ((_, obj),) = open_trace(path).json_messages("/x")
    assert obj == {"a": None, "b": [1.0, None], "c": 2.5}


def test_encode_json_parses_to_what_the_json_module_writes_with_non_finite_values_as_null():
    import json
    from pathlib import Path

    from mmr_trace.writer import _finite_only, _json_default, encode_json

    rng = np.random.default_rng(15)
    floats = [*rng.normal(0, 1e3, 200).tolist(), *(10.0 ** rng.uniform(-300, 300, 200)).tolist(), -0.0, 5e-324,
              1.7976931348623157e308, 1e-05, 1e16, 0.1]
    obj = {"floats": floats, "bad": [float("nan"), float("inf"), -float("inf")], "np": np.array([1.5, np.nan]),
           "np_scalars": [np.float64(2.5), np.float32(0.25), np.int64(-7), np.bool_(True)], 3: "int key",
           "set": {"b", "a"}, "path": Path("/tmp/x"), "text": "état ✓", "nested": {"t": ({"sec": 1, "nsec": 2},)}}
    mine = json.loads(encode_json(obj))
    theirs = json.loads(json.dumps(_finite_only(obj), default=_json_default))
    assert mine == theirs
    assert mine["bad"] == [None, None, None] and mine["np"] == [1.5, None] and mine["3"] == "int key"
    assert all(a == b for a, b in zip(mine["floats"], floats, strict=True))  # every float round-trips exactly
    with pytest.raises(TypeError):
        encode_json({"x": object()})


def test_round_significant_keeps_ten_digits_and_prints_short():
    a = np.array([0.0, -1.1102230246251565e-16, 3.999999999123, 123456.789012345, 1e-300, np.inf, np.nan, -7e25])
    r = round_significant(a)
    ok = np.isfinite(a) & (a != 0)
    assert np.all(np.abs(r[ok] - a[ok]) <= 5e-10 * np.abs(a[ok]) + 1e-300)
    assert repr(float(r[2])) == "3.999999999" and repr(float(r[3])) == "123456.789"
    assert r[0] == 0.0 and np.isinf(r[5]) and np.isnan(r[6])


def _settle(w: TraceWriter) -> None:
    for _ in range(120_000):  # a hang guard of 10 min; on an idle machine this takes milliseconds
        if w.queue_depth == 0:
            time.sleep(0.01)  # the last item may still be in hand
            return
        time.sleep(0.005)
    raise AssertionError("writer did not drain")


def test_dropped_ticks_lose_only_their_timing(tmp_path, circle_plan):
    """RunLog rows persist, so the next tick that gets through writes the rows the dropped ones skipped."""
    base = run_lockstep(circle_plan, 120)
    path = tmp_path / "backfill.mcap"
    w = TraceWriter(path, metadata={}, queue_size=8)
    rec = RunRecorder(w, circle_plan, base.log)
    _settle(w)
    gate = _Gate(w)
    for k, t, timing in base.ticks[:100]:
        rec.tick(k, t, timing)  # 8 fit, 92 are dropped
    gate.release.set()
    _settle(w)
    for k, t, timing in base.ticks[100:110]:
        rec.tick(k, t, timing)
        _settle(w)
    r = rec.close(None)  # rows 110..119 were never ticked: close writes them too
    assert r["dropped"] == {"tick": 92}
    assert r["timing_records"] == 18 and r["ticks_recorded"] == 120 and r["ticks_backfilled"] == 92 + 10
    trace = open_trace(path)
    s = load_series(trace)["youbot"]
    assert s.k.tolist() == list(range(120))
    np.testing.assert_allclose(s.q, base.log.robot("youbot").q[:120], rtol=1e-9)
    assert [m["k"] for _, m in trace.json_messages("/timing")] == list(range(8)) + list(range(100, 110))
    # a backfilled row's log time is its place on the period grid before the tick that wrote it
    assert s.log_ns[50] == base.ticks[100][1] - 50 * 2_800_000
    assert s.log_ns[115] == base.ticks[109][1] + 6 * 2_800_000


def test_reading_a_trace_needs_its_codec(tmp_path, monkeypatch):
    path = tmp_path / "z.mcap"
    with TraceWriter(path, metadata={}, compression="zstd") as w:
        w.frame("A", "tx", 1, _state(0))
    import builtins

    real = builtins.__import__

    def no_zstd(name, *a, **kw):
        if name == "zstandard":
            raise ImportError(name)
        return real(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_zstd)
    with pytest.raises(TraceError, match="zstandard"):
        open_trace(path)
