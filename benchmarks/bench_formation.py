"""Issue 11's groups of N robots in real time: the formation ring cut to N robots, beside a bare thread.

Run: .venv/bin/python benchmarks/bench_formation.py [--robots 1,2,4,8,16] [--seconds 15]
     [--one-emulator-process] [--json]

For each N, scenarios/formation_ring.toml is cut to its first N robots (R00 on the circle, R01..
R(N-1) each following and coupled to the one before, eq. 44; the ring's closing edge R(15) -> R00
only exists at N = 16) and its duration to --seconds, then run in real time at 2.8 ms as
`mmr-server run --realtime` runs it (mmr_server.runner.run_scenario on uvloop: server on loopback,
one emulator process per robot). A bare Python thread sleeping to absolute 2.8 ms deadlines runs in
its own process for the same span: its misses (wake-ups a period or more late) are what this
machine does to a sleeping thread at the same time, the floor of late ticks.

Per N it prints the server's late ticks (a tick ending after its period), fallback ticks (the
deadline passed without every robot's State), skipped periods, the tick's p99 and the bare
thread's misses, and at the end the largest N with 0 late ticks. Nothing is asserted: the machine is
shared and the numbers are noisy; read each N against the bare thread of the same run.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import bare_sleeper  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PERIOD_NS = 2_800_000
RING = ROOT / "scenarios" / "formation_ring.toml"


def cut_ring(n: int, seconds: float) -> dict:
    """formation_ring.toml's data cut to its first n robots and to `seconds` (criteria: completed only)."""
    data = tomllib.loads(RING.read_text())
    robots = data["robots"][:n]
    if len(robots) < n:
        raise SystemExit(f"{RING.name} has {len(data['robots'])} robots, asked for {n}")
    keep = {r["id"] for r in robots}
    data["robots"] = robots
    data["couplings"] = [c for c in data.get("couplings", []) if c["robot"] in keep and c["neighbour"] in keep]
    used_maps = {r["reference"].get("map") for r in robots if isinstance(r.get("reference"), dict)}
    used_maps |= {c.get("map") for c in data["couplings"]}
    data["maps"] = {k: v for k, v in data.get("maps", {}).items() if k in used_maps}
    emulator = data.get("emulator")
    if isinstance(emulator, dict) and isinstance(emulator.get("robots"), dict):
        emulator["robots"] = {k: v for k, v in emulator["robots"].items() if k in keep}
    data["duration_s"] = seconds
    ref = robots[0].get("reference", {})
    if isinstance(ref, dict) and "t_end_s" in ref:
        ref["t_end_s"] = max(float(ref["t_end_s"]), seconds)
    data["criteria"] = [{"metric": "completed"}]
    data["name"] = f"formation_ring_{n}"
    return data


def _loop_factory():
    try:
        import uvloop
    except ImportError:
        return None
    return uvloop.new_event_loop


def _run_ring(n: int, seconds: float, stale_periods: int, one_process: bool) -> dict:
    from mmr_server.runner import emulator_settings, run_scenario

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"formation_ring_{n}.toml"
        path.write_text(tomli_w.dumps(cut_ring(n, seconds)))
        settings = emulator_settings(stale_periods=stale_periods, command_timeout_periods=stale_periods)
        with asyncio.Runner(loop_factory=_loop_factory()) as runner:
            out = runner.run(run_scenario(path, lockstep=False, settings=settings, timeout_s=seconds * 3 + 120,
                                          one_emulator_process=one_process))
    if out.result is None:
        return {"error": "; ".join(out.errors) or "no result"}
    return out.result.summary


def _p(d: dict | None, key: str) -> float:
    """A distribution's figure (NaN when the run stopped before there was one)."""
    v = d.get(key) if d else None
    return float("nan") if v is None else float(v)


def measure(n: int, seconds: float, stale_periods: int, one_process: bool = False) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    # The bare thread spans the run and its start-up (the emulators' imports, the handshakes).
    span = seconds + 6.0
    sleeper = ctx.Process(target=bare_sleeper, args=(span, q), daemon=True)
    sleeper.start()
    summary = _run_ring(n, seconds, stale_periods, one_process)
    lateness = np.asarray(q.get(timeout=span + 120))
    sleeper.join(10.0)
    row = {
        "robots": n,
        "bare_thread_deadlines": int(lateness.size),
        "bare_thread_misses": int(np.sum(lateness >= PERIOD_NS)),
        "bare_thread_lateness_p99_us": float(np.percentile(lateness, 99) / 1e3) if lateness.size else float("nan"),
        "load_average": os.getloadavg(),
    }
    if "error" in summary:
        row["error"] = summary["error"]
        return row
    d = summary["deadlines"]
    row.update(
        completed=bool(summary.get("completed")),
        stop=summary.get("stop", {}).get("code") if summary.get("stop") else None,
        ticks=d["ticks"],
        late_ticks=d["late_ticks"],
        fallback_ticks=d["fallback_ticks"],
        skipped_ticks=d["skipped_ticks"],
        late_states=sum(d["late_states"].values()),
        tick_interval_p99_us=_p(d["tick_interval"], "p99_us"),
        control_p50_us=_p(d["phases"].get("control"), "p50_us") + _p(d["phases"].get("reference"), "p50_us"),
        round_trip_p99_us=_p(d["round_trip_state_to_command"], "p99_us"),
    )
    return row


def _fmt(r: dict) -> str:
    head = f"N = {r['robots']:2d}: "
    tail = (f"| bare thread misses {r['bare_thread_misses']:3d}/{r['bare_thread_deadlines']} "
            f"(lateness p99 {r['bare_thread_lateness_p99_us']:7.0f} us); load "
            + ", ".join(f"{x:.1f}" for x in r["load_average"]))
    if "error" in r:
        return head + f"run failed: {r['error']} " + tail
    return (head + f"ticks {r['ticks']:5d}, late {r['late_ticks']:4d}, fallback {r['fallback_ticks']:4d} "
            f"(late States {r['late_states']:4d}), skipped {r['skipped_ticks']:4d}, tick interval p99 "
            f"{r['tick_interval_p99_us']:7.0f} us, control p50 {r['control_p50_us']:5.0f} us, "
            f"State->Command p99 {r['round_trip_p99_us']:7.0f} us, {r['stop']} " + tail)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", default="1,2,4,8,16", help="comma-separated group sizes (default 1,2,4,8,16)")
    ap.add_argument("--seconds", type=float, default=15.0, help="simulated (= real) seconds per run (default 15)")
    ap.add_argument("--stale-periods", type=int, default=10, help="as mmr-server run's default (a real robot: 3)")
    ap.add_argument("--one-emulator-process", action="store_true",
                    help="host the N robots in one emulator process (default: one per robot, as N robots would "
                         "be N machines; on this one, N processes compete with the server for 2 cores)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sizes = [int(x) for x in args.robots.split(",")]
    print(f"formation ring in real time at 2.8 ms, {args.seconds:g} s per N, beside a bare sleeping thread:",
          flush=True)
    rows = []
    for n in sizes:
        row = measure(n, args.seconds, args.stale_periods, args.one_emulator_process)
        rows.append(row)
        print("  " + _fmt(row), flush=True)
    ok = [r["robots"] for r in rows if r.get("completed") and r.get("late_ticks") == 0]
    print(f"largest N with 0 late ticks: {max(ok) if ok else 'none'} (of {sizes})")
    if args.json:
        json.dump(rows, sys.stdout, indent=2)


if __name__ == "__main__":
    main()
