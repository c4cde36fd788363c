"""Soak: `mmr-server serve` and emulator processes in real time for a long while; does anything grow?

Run: python benchmarks/soak.py --minutes 60 [--run-s 4] [--sample-s 10] [--warmup-s 120] [--trace]
     [--stale-periods 10] [--no-lockstep] [--json out/soak.json] [--keep]

The server serves three `repeat = true` groups (protocol 1.1 auth required, secrets generated for the
run): `circle` (tracking_circle, one robot, real time), `box` (sync_box, robots A and B, real time) and
`ls` (tracking_circle as robot L, lockstep, one run per --run-s). Each group's scenario is cut to
--run-s seconds, so the groups run again and again: a leak per run (results, arenas, fds, trace
workers) shows as a slope. Each run's emulator processes are fresh (a robot is one run), so the
emulators' RSS is a per-process level, not a trend.

Every --sample-s seconds: RSS (VmRSS) of the server, of its child processes (trace workers, with
--trace) and of every live emulator, and the server's open fds. At the end: the server's RSS and fd
slopes after the warm-up (least squares; target flat, < 1 MB/h), the runs and how they ended, and the
late / fallback / skipped ticks of the real-time runs (from the summaries the server wrote).

Numbers on a shared machine are noisy (late ticks most of all); the RSS slope is what this is for.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import Counter
from pathlib import Path

import tomli_w

from mmr_server.runner import emulator_command, emulator_config, write_throwaway_secrets
from mmr_server.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import child_pids  # noqa: E402


def _server_command() -> list[str]:
    exe = Path(sys.executable).with_name("mmr-server")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "mmr_server.cli"]


def _cut(name: str, run_s: float, rename: dict[str, str] | None = None) -> dict:
    with (SCENARIOS / name).open("rb") as f:
        data = copy.deepcopy(tomllib.load(f))
    data["duration_s"] = run_s
    data["criteria"] = [{"metric": "completed"}]  # a cut run cannot meet the paper's end criteria
    for r in data["robots"]:
        r["id"] = (rename or {}).get(r["id"], r["id"])
        desc = r.get("description")
        if desc and desc != "youbot":
            r["description"] = str((SCENARIOS / desc).resolve())
    return data


def _rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _fds(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def _slope_per_h(ts_s: list[float], ys: list[float]) -> float | None:
    if len(ts_s) < 3:
        return None
    return statistics.linear_regression(ts_s, ys).slope * 3600.0


class _Group:
    def __init__(self, name: str, robots: list[str], lockstep: bool, emu_cfg: Path, pause_s: float):
        self.name, self.robots, self.lockstep, self.emu_cfg, self.pause_s = name, robots, lockstep, emu_cfg, pause_s
        self.procs: list[subprocess.Popen] = []
        self.next_start = 0.0
        self.spawned = 0
        self.exit_codes: Counter = Counter()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--run-s", type=float, default=4.0, help="each run's simulated duration")
    ap.add_argument("--sample-s", type=float, default=10.0)
    ap.add_argument("--warmup-s", type=float, default=120.0, help="samples before this are left out of the slope")
    ap.add_argument("--stale-periods", type=int, default=10,
                    help="server.stale_periods and the robots' watchdog (raise it on a loaded machine)")
    ap.add_argument("--trace", action="store_true", help="also write an MCAP trace per run (trace workers)")
    ap.add_argument("--no-lockstep", action="store_true", help="leave out the lockstep group")
    ap.add_argument("--json", type=Path, help="write every sample and the result here")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (logs, summaries)")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="mmr-soak-"))
    specs = [("circle", "tracking_circle.toml", None, False), ("box", "sync_box.toml", None, False)]
    if not args.no_lockstep:
        specs.append(("ls", "tracking_circle.toml", {"youbot": "L"}, True))
    groups_cfg, groups = [], []
    all_ids = []
    for name, file, rename, lockstep in specs:
        data = _cut(file, args.run_s, rename)
        sc_path = tmp / f"{name}.toml"
        sc_path.write_text(tomli_w.dumps(data))
        ids = [r["id"] for r in data["robots"]]
        all_ids += ids
        emu_path = tmp / f"{name}.emulator.toml"
        emu_path.write_text(tomli_w.dumps(emulator_config(load_scenario(sc_path))))
        groups_cfg.append({"name": name, "scenario": str(sc_path), "mode": "lockstep" if lockstep else "realtime",
                           "repeat": True})
        groups.append(_Group(name, ids, lockstep, emu_path, pause_s=args.run_s if lockstep else 0.0))
    secrets = write_throwaway_secrets(tmp / "secrets.toml", all_ids)
    summaries = tmp / "summaries"
    server_cfg = {
        "schema": "mmr-server/1",
        "server": {
            "host": "127.0.0.1", "port": 0, "stale_periods": args.stale_periods,
            "command_timeout_periods": args.stale_periods,
            "fault_timeout_s": 0.25, "secrets_file": str(secrets), "require_auth": True,
            "summary_dir": str(summaries), **({"trace_dir": str(tmp / "traces")} if args.trace else {}),
        },
        "groups": groups_cfg,
    }
    cfg_path = tmp / "server.toml"
    cfg_path.write_text(tomli_w.dumps(server_cfg))
    server_log = (tmp / "server.log").open("w+")
    emu_log = (tmp / "emulators.log").open("w")
    server = subprocess.Popen([*_server_command(), "--log-level", "info", "serve", "--config", str(cfg_path)],
                              stderr=server_log, stdout=server_log)
    port = None
    t_wait = time.monotonic() + 60
    while port is None and time.monotonic() < t_wait and server.poll() is None:
        time.sleep(0.2)
        m = re.search(r"listening on 127\.0\.0\.1:(\d+)", (tmp / "server.log").read_text())
        port = int(m.group(1)) if m else None
    if port is None:
        print((tmp / "server.log").read_text(), file=sys.stderr)
        print("soak: the server did not start", file=sys.stderr)
        server.kill()
        return 1
    emu = emulator_command()
    print(f"soak: server pid {server.pid} on port {port}; {args.minutes:g} min, runs of {args.run_s:g} s, "
          f"groups {[g.name for g in groups]}, trace {'on' if args.trace else 'off'}; files in {tmp}", flush=True)

    samples: list[dict] = []
    t0 = time.monotonic()
    t_end = t0 + args.minutes * 60.0
    next_sample = t0
    try:
        while time.monotonic() < t_end and server.poll() is None:
            now = time.monotonic()
            for g in groups:
                if g.procs and all(p.poll() is not None for p in g.procs):
                    for p in g.procs:
                        g.exit_codes[p.returncode] += 1
                    g.procs = []
                    g.next_start = now + g.pause_s
                if not g.procs and now >= g.next_start:
                    for rid in g.robots:
                        cmd = [*emu, "--connect", f"127.0.0.1:{port}", "--robot", rid, "--config", str(g.emu_cfg),
                               "--secret-file", str(secrets), "--lockstep" if g.lockstep else "--realtime",
                               "--connect-retry", "5"]
                        g.procs.append(subprocess.Popen(cmd, stdout=emu_log, stderr=emu_log))
                    g.spawned += 1
            if now >= next_sample:
                next_sample += args.sample_s
                kids = child_pids(server.pid)
                emus = {f"{g.name}:{i}": p.pid for g in groups for i, p in enumerate(g.procs) if p.poll() is None}
                s = {
                    "t_s": round(now - t0, 1),
                    "server_rss_kb": _rss_kb(server.pid),
                    "server_fds": _fds(server.pid),
                    "server_children": len(kids),
                    "children_rss_kb": [_rss_kb(k) for k in kids],
                    "emulator_rss_kb": {k: _rss_kb(pid) for k, pid in emus.items()},
                    "runs_done": len(list(summaries.glob("*.json"))) if summaries.exists() else 0,
                }
                samples.append(s)
                print(f"  t {s['t_s']:7.1f} s  server RSS {(s['server_rss_kb'] or 0) / 1024:7.1f} MB  fds "
                      f"{s['server_fds']}  children {s['server_children']}  runs {s['runs_done']}", flush=True)
            time.sleep(0.05)
    finally:
        for g in groups:
            for p in g.procs:
                p.kill()
                p.wait()
        server.terminate()
        try:
            server.wait(timeout=60)
        except subprocess.TimeoutExpired:
            server.kill()
    crashed = server.returncode not in (0, -15)

    runs = []
    for f in sorted(summaries.glob("*.json")) if summaries.exists() else []:
        d = json.loads(f.read_text())
        dl = d.get("deadlines") or {}
        runs.append({"group": d.get("group"), "code": (d.get("stop") or {}).get("code"), "mode": dl.get("mode"),
                     "ticks": dl.get("ticks"), "late_ticks": dl.get("late_ticks") or 0,
                     "fallback_ticks": dl.get("fallback_ticks") or 0, "skipped_ticks": dl.get("skipped_ticks") or 0})
    warm = [s for s in samples if s["t_s"] >= args.warmup_s and s["server_rss_kb"] is not None]
    ts = [s["t_s"] for s in warm]
    rss_slope = _slope_per_h(ts, [s["server_rss_kb"] / 1024 for s in warm])
    fd_slope = _slope_per_h(ts, [s["server_fds"] for s in warm])
    rt = [r for r in runs if r["mode"] == "realtime"]
    emu_rss = [v for s in samples for v in s["emulator_rss_kb"].values() if v]
    result = {
        "minutes": args.minutes, "run_s": args.run_s, "trace": args.trace, "stale_periods": args.stale_periods,
        "warmup_s": args.warmup_s,
        "server_crashed": crashed, "server_returncode": server.returncode,
        "server_rss_mb": {"first": samples[0]["server_rss_kb"] / 1024 if samples else None,
                          "after_warmup": warm[0]["server_rss_kb"] / 1024 if warm else None,
                          "last": warm[-1]["server_rss_kb"] / 1024 if warm else None,
                          "max": max((s["server_rss_kb"] or 0) for s in samples) / 1024 if samples else None,
                          "slope_mb_per_h": rss_slope},
        "server_fds": {"first": samples[0]["server_fds"] if samples else None,
                       "last": samples[-1]["server_fds"] if samples else None,
                       "max": max((s["server_fds"] or 0) for s in samples) if samples else None,
                       "slope_per_h": fd_slope},
        "server_children_max": max((s["server_children"] for s in samples), default=0),
        "emulator_rss_mb": {"median": statistics.median(emu_rss) / 1024 if emu_rss else None,
                            "max": max(emu_rss) / 1024 if emu_rss else None},
        "runs": len(runs), "runs_by_group": dict(Counter(r["group"] for r in runs)),
        "stops": dict(Counter(r["code"] for r in runs)),
        "emulator_exit_codes": {g.name: dict(g.exit_codes) for g in groups},
        "realtime_ticks": sum(r["ticks"] or 0 for r in rt),
        "late_ticks": sum(r["late_ticks"] for r in rt),
        "fallback_ticks": sum(r["fallback_ticks"] for r in rt),
        "skipped_ticks": sum(r["skipped_ticks"] for r in rt),
    }
    if rss_slope is not None and runs:
        hours = (ts[-1] - ts[0]) / 3600 if len(ts) > 1 else 0
        runs_per_h = len(runs) / (args.minutes / 60)
        result["server_rss_kb_per_run"] = rss_slope * 1024 / runs_per_h if runs_per_h else None
        result["slope_window_h"] = hours
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"result": result, "samples": samples, "runs": runs}, indent=1) + "\n")
    errors = [line for line in (tmp / "server.log").read_text().splitlines() if "Traceback" in line]
    if errors:
        print(f"soak: {len(errors)} tracebacks in the server log", file=sys.stderr)
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 1 if crashed or errors else 0


if __name__ == "__main__":
    sys.exit(main())
