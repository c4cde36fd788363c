"""`--live` end to end, without and with a trace file: a lockstep run through the server, the emulator
and the trace worker process, with a Foxglove-protocol client on 127.0.0.1. What the server's handle
sent the worker, or did not (every wire frame, the ticks between two viewer frames), is counted
exactly; what the client receives depends on when it connects, so only its spacing (and, with a
file, its equality to the file's rows) is checked, never how much of it arrived.
"""

from __future__ import annotations

import asyncio
import json
import threading
import tomllib

import pytest
import tomli_w

from mmr_server.runner import emulator_settings, run_scenario
from mmr_trace import schemas as S

from .lockstep import SCENARIOS
from .viewer import free_port, watch

PATIENT_LOCKSTEP = emulator_settings(lockstep_timeout_s=120.0, stop_timeout_s=60.0)
HANG_GUARD_S = 600.0


def _client(port: int, stop: threading.Event, got: dict) -> None:
    def keep(topic: str, log_time: int, payload: bytes) -> None:
        got.setdefault(topic, []).append((log_time, json.loads(payload)))

    watch(port, stop, keep, connect_attempts=1200, poll_s=0.2)  # bounded: 60 s for the worker to start


def _watched_run(tmp_path, **run_kw):
    """A 1 s lockstep cut of the circle with --live, a client subscribed from the start: (outcome,
    {topic: [(log time, message)]})."""
    data = tomllib.loads((SCENARIOS / "tracking_circle.toml").read_text())
    data["duration_s"] = 1.0
    data["criteria"] = [{"metric": "completed"}]  # a 1 s cut of the circle meets no accuracy criterion
    path = tmp_path / "circle.toml"
    path.write_text(tomli_w.dumps(data))
    port = free_port()
    stop, got = threading.Event(), {}
    client = threading.Thread(target=_client, args=(port, stop, got), daemon=True)
    client.start()
    try:
        out = asyncio.run(run_scenario(path, lockstep=True, live=("127.0.0.1", port), settings=PATIENT_LOCKSTEP,
                                       timeout_s=HANG_GUARD_S, **run_kw))
    finally:
        stop.set()
        client.join(10)
    assert out.ok, out.errors
    return out, got


def test_a_live_only_run_sends_the_worker_no_frames_and_one_tick_per_viewer_frame(tmp_path):
    out, got = _watched_run(tmp_path)
    s = out.result.summary
    tr = s["trace"]
    assert "error" not in tr and tr["dropped_total"] == 0, tr
    sess = s["robots_sessions"]["youbot"]
    ticks = s["ticks"]
    assert ticks == 358
    # No wire frame reached the worker (the core hands a live-only recorder none), and no tick was lost:
    # each was either sent or held back by the gate.
    assert tr["sent_to_worker"]["frame"] == 0 and set(tr["not_sent_live_only"]) == {"tick"}, tr
    assert sess["states"] >= ticks and sess["commands"] == ticks
    sent = ticks - tr["not_sent_live_only"]["tick"]
    assert tr["sent_to_worker"]["tick"] == sent
    assert 1 <= sent < ticks  # the first tick, then one per 1/60 s of the loop's clock
    assert tr["ticks_backfilled"] == 0 and tr["ticks_recorded"] <= sent
    ctrl = got.get(S.robot_topic("youbot", "control"), [])
    times = [t for t, _ in ctrl]
    assert all(b - a >= 1e9 / 60 for a, b in zip(times, times[1:], strict=False))
    assert len({m["k"] for _, m in ctrl}) == len(ctrl)


def test_a_traced_live_run_writes_every_tick_to_the_file_and_shows_the_same_rows_live(tmp_path):
    from mmr_trace import open_trace

    out, got = _watched_run(tmp_path, trace_path=tmp_path / "run.mcap", live_rate_hz=30.0)
    s = out.result.summary
    ticks, tr = s["ticks"], s["trace"]
    # With a file the worker gets every frame and tick (no thinning at the source) and writes them all.
    assert "error" not in tr and tr["dropped_total"] == 0, tr
    assert tr["sent_to_worker"]["tick"] == ticks and tr["ticks_recorded"] == ticks, tr
    assert tr["sent_to_worker"]["frame"] >= 2 * ticks and "not_sent_live_only" not in tr
    control = S.robot_topic("youbot", "control")
    in_file = {m.json()["k"]: m.json() for m in open_trace(tmp_path / "run.mcap").messages([control])}
    assert sorted(in_file) == list(range(ticks))
    # The viewer saw the run thinned to the rate asked for (30 Hz), each row equal to the file's row of its tick.
    seen = got.get(control, [])  # possibly none: the run may end before the client subscribes
    times = [t for t, _ in seen]
    assert all(b - a >= 1e9 / 30 for a, b in zip(times, times[1:], strict=False))
    assert all(msg == in_file[msg["k"]] for _, msg in seen)


def test_live_rate_is_checked_and_needs_live(tmp_path, capsys):
    from mmr_server.cli import EXIT_USAGE, main

    scenario = str(SCENARIOS / "tracking_circle.toml")
    for bad in ("-1", "nan", "fast"):
        with pytest.raises(SystemExit) as exc:
            main(["run", scenario, "--live", "127.0.0.1:0", "--live-rate", bad])
        assert exc.value.code == 2
        assert "--live-rate" in capsys.readouterr().err
    assert main(["run", scenario, "--live-rate", "30"]) == EXIT_USAGE
    assert "--live-rate needs --live" in capsys.readouterr().err
