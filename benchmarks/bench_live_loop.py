"""Issue 15's loop cost of a live viewer: the real-time sync scenario's state->command round trip with
no live view, and with `--live` and a Foxglove WebSocket client subscribed to every channel, in one
invocation (runs alternate, so a drift of the shared machine hits both; each round starts with the
next variant, so no variant always runs first).

Run: .venv/bin/python benchmarks/bench_live_loop.py [--seconds 30] [--rounds 2] [--baseline-tree DIR]
     [--diagnose] [--repeat-baseline]
     .venv/bin/python benchmarks/bench_live_loop.py --windows 3 [--seconds 60] [--rounds 3]

`--windows S` measures within one run: the viewer connects for S s and leaves for S s in turn, and
the ticks of the connected windows are compared with those of the gaps after them (seconds apart,
so neither the run's luck nor the machine's drift tells them apart). The gaps are a live view with
no client; the other mode compares whole runs, with a live view and without.

Each run is a fresh interpreter (the server) with its two emulator processes, and with `--live` the
trace worker and the viewer (its own process). Per run: the round trip's p50/p99/p99.9, the rates
the viewer received, and each process's CPU over the run's 10-90 % (/proc/<pid>/stat utime+stime).
`--baseline-tree DIR` adds a third variant, `--live` with another source tree first on the path
(e.g. `git archive <commit> | tar -x -C DIR`: the code before a change), in the same alternation.

Target (issue 15): the round trip's p99 moves by no more than 10 % with a viewer connected. Prints
numbers and the ratio; asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from mmr_server.runner import emulator_settings, run_scenario

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.trace.viewer import free_port, watch  # noqa: E402  (shared with the live view's tests)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import child_pids  # noqa: E402

_TICK_S = 1 / os.sysconf("SC_CLK_TCK")
_POLICIES = {0: "normal", 3: "batch", 5: "idle", 1: "fifo", 2: "rr"}


def _role(cmdline: str) -> str:
    if "trace_worker" in cmdline:
        return "worker"
    if "emulator" in cmdline:
        return "emulator"
    if "resource_tracker" in cmdline:
        return "mp-tracker"
    if "multiprocessing" in cmdline:
        return "viewer"
    return "other"


class CpuSampler:
    """CPU seconds (utime + stime, /proc/<pid>/stat) of this process (the server) and of every
    descendant (emulators, trace worker, viewer), sampled every 0.2 s with a time stamp, so that
    `by_role(t0, t1)` gives each role's CPU over the run's steady part (no imports, no shutdown).
    """

    def __init__(self, period_s: float = 0.2):
        self._period_s = period_s
        self._stop = threading.Event()
        self._roles: dict[int, str] = {}
        self.sched: dict[int, tuple[str, int]] = {}
        self.samples: list[tuple[float, dict[int, float]]] = []
        self._t = threading.Thread(target=self._loop, daemon=True)

    def _stat(self, pid: int) -> float | None:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            return None
        self.sched[pid] = (_POLICIES.get(int(fields[38]), fields[38]), int(fields[16]))  # policy, nice
        return (int(fields[11]) + int(fields[12])) * _TICK_S  # utime, stime

    def _sample(self) -> None:
        me = os.getpid()
        snap = {me: self._stat(me)}
        self._roles[me] = "server"
        todo = child_pids(me)
        while todo:
            pid = todo.pop()
            todo += child_pids(pid)
            cpu = self._stat(pid)
            if cpu is None:
                continue
            if self._roles.get(pid, "other") == "other":  # just forked: still the parent's command line
                try:
                    with open(f"/proc/{pid}/cmdline", "rb") as f:
                        self._roles[pid] = _role(f.read().replace(b"\0", b" ").decode(errors="replace"))
                except OSError:
                    continue
            snap[pid] = cpu
        self.samples.append((time.monotonic(), snap))

    def _loop(self) -> None:
        while not self._stop.wait(self._period_s):
            self._sample()

    def __enter__(self) -> CpuSampler:
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()

    def by_role(self, t0: float, t1: float) -> tuple[float, dict[str, float]]:
        """(seconds, {role: CPU seconds}) between the first sample after t0 and the last before t1."""
        inside = [s for s in self.samples if t0 <= s[0] <= t1]
        if len(inside) < 2:
            return 0.0, {}
        (ta, a), (tb, b) = inside[0], inside[-1]
        out: dict[str, float] = {}
        for pid, cpu in b.items():
            if pid in a and cpu is not None and a[pid] is not None:
                role = self._roles[pid]
                out[role] = out.get(role, 0.0) + cpu - a[pid]
        out.pop("mp-tracker", None)
        return tb - ta, out

    def scheduling(self, role: str) -> str:
        """How the processes of a role were scheduled (policy/nice), as last sampled."""
        return ", ".join(sorted({f"{p}/nice {n}" for pid, (p, n) in self.sched.items()
                                 if self._roles.get(pid) == role})) or "-"


class _Marks:
    """The runner's progress stream: when the run passed 10 % and 90 % of its ticks."""

    def __init__(self):
        self.at: dict[int, float] = {}

    def write(self, text: str) -> None:
        if "%)" in text:
            pct = int(text.split("(")[1].split("%")[0])
            self.at.setdefault(pct, time.monotonic())

    def flush(self) -> None:
        pass


def _viewer(port: int, stop, out_q, nice: int, windows_s: float | None = None) -> None:
    """The viewer, in its own process (in the server's it would compete for the interpreter lock).
    `windows_s`: connected for that long, then away for that long, in turn until the run ends; it
    reports when it was connected (monotonic ns)."""
    if nice:
        os.nice(nice)
    counts: dict = {}
    connected: list[tuple[int, int]] = []

    def count(topic: str, log_time: int, payload: bytes) -> None:
        counts[topic] = counts.get(topic, 0) + 1

    if windows_s is None:
        watch(port, stop, count, connect_attempts=600, poll_s=0.5)
    else:
        attempts = 600  # the first connection waits for the trace worker to start its server
        while not stop.is_set():
            span = watch(port, stop, count, connect_attempts=attempts, poll_s=0.5, for_s=windows_s)
            if span is None:
                break
            connected.append(span)
            attempts = 20
            stop.wait(windows_s)
    out_q.put((counts, connected))


def _in_and_out(start_ns: np.ndarray, rtt_ns: np.ndarray, connected: list[tuple[int, int]], lo_ns: float,
                hi_ns: float) -> list[tuple[list[float], list[float]]]:
    """Per connected window, (its ticks' round trips, those of the gap after it) in us, in one run: the
    two are seconds apart, so the machine's drift and the run's own luck (placement, start-up) hit
    both. Only ticks between lo_ns and hi_ns (the run's 10-90 %) count, and only whole pairs."""
    ok = np.isfinite(start_ns) & (start_ns >= lo_ns) & (start_ns <= hi_ns)
    pairs = []
    for i, (a, b) in enumerate(connected):
        nxt = connected[i + 1][0] if i + 1 < len(connected) else hi_ns
        on = rtt_ns[ok & (start_ns >= a) & (start_ns < b)]
        off = rtt_ns[ok & (start_ns >= b) & (start_ns < nxt)]
        on, off = on[np.isfinite(on)], off[np.isfinite(off)]
        if on.size >= 500 and off.size >= 500:  # a whole window each (not one cut by 10 % or 90 %)
            pairs.append((np.round(on / 1e3, 1).tolist(), np.round(off / 1e3, 1).tolist()))
    return pairs


def _compare(pairs: list[tuple[list[float], list[float]]], resamples: int = 1000) -> dict:
    """Connected against away over window pairs: p50s, pooled p99s and their ratio - 1, with a 95 %
    interval from resampling whole pairs (a bootstrap: the slow bursts that make a p99 come in
    clusters, so the pair, not the tick, is the unit that varies). The noise floor: the gaps alone,
    split by turns into two halves, one against the other, with its interval the same way."""
    on = [np.asarray(a) for a, _ in pairs]
    off = [np.asarray(b) for _, b in pairs]

    def ratio(x, y, idx) -> float:
        return float(np.percentile(np.concatenate([x[i] for i in idx]), 99)
                     / np.percentile(np.concatenate([y[i] for i in idx]), 99) - 1)

    rng = np.random.default_rng(15)  # the interval's draws, fixed so a rerun on the same data agrees
    n = len(pairs)
    every = np.arange(n)
    draws = [rng.integers(0, n, n) for _ in range(resamples)]
    out = {"pairs": n, "on_p50_us": float(np.median(np.concatenate(on))),
           "off_p50_us": float(np.median(np.concatenate(off))),
           "on_p99_us": float(np.percentile(np.concatenate(on), 99)),
           "off_p99_us": float(np.percentile(np.concatenate(off), 99)),
           "ratio": ratio(on, off, every),
           "ci": np.percentile([ratio(on, off, d) for d in draws], [2.5, 97.5]).tolist()}
    half = n // 2
    if half:
        a, b = off[0::2][:half], off[1::2][:half]
        out["a_a"] = ratio(b, a, np.arange(half))
        out["a_a_ci"] = np.percentile([ratio(b, a, d % half) for d in draws], [2.5, 97.5]).tolist()
    return out


def _run(seconds: float, live: bool, trace: bool = False, viewer_nice: int | None = 0, windows_s: float | None = None,
         rate_hz: float | None = None) -> tuple[dict, dict, tuple, dict | None, str | None, list]:
    """`viewer_nice`: the viewer process's nice value; None: live view published, no viewer."""
    data = tomllib.loads((ROOT / "scenarios" / "sync_box.toml").read_text())
    data["duration_s"] = seconds
    data["criteria"] = [{"metric": "completed"}]
    counts: dict = {}
    ctx = mp.get_context("spawn")
    stop, out_q = ctx.Event(), ctx.Queue()
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "sync_box_rt.toml"
        p.write_text(tomli_w.dumps(data))
        port = free_port()
        viewer = (ctx.Process(target=_viewer, args=(port, stop, out_q, viewer_nice, windows_s), daemon=True)
                  if live and viewer_nice is not None else None)
        if viewer is not None:
            viewer.start()
        marks = _Marks()
        with CpuSampler() as cpu:
            out = asyncio.run(run_scenario(p, lockstep=False, timeout_s=seconds * 3 + 60,
                                           trace_path=Path(tmp) / "run.mcap" if trace else None,
                                           settings=emulator_settings(stale_periods=100, command_timeout_periods=100),
                                           live=("127.0.0.1", port) if live else None, live_rate_hz=rate_hz,
                                           progress_stream=marks))
            stop.set()
        connected: list = []
        if viewer is not None:
            counts, connected = out_q.get(timeout=30)
            viewer.join(5)
    if out.result is None:
        raise SystemExit(f"run failed: {out.errors}")
    # A run that stopped early has no 90 % mark: up to its last one (not into the shutdown).
    t0, t1 = marks.at.get(10, 0.0), marks.at.get(90, max(marks.at.values(), default=0.0))
    s = out.result.summary
    tm = out.result.timing
    split = _in_and_out(tm.start, tm.round_trip, connected, t0 * 1e9, t1 * 1e9) if windows_s else []
    if windows_s:  # what the viewer received is then per second connected
        counts = {t: n * 1e9 / max(1, sum(b - a for a, b in connected)) * seconds for t, n in counts.items()}
    return (s["deadlines"], counts, (*cpu.by_role(t0, t1), cpu.scheduling("worker")), s.get("trace"),
            s.get("stop", {}).get("code") if isinstance(s.get("stop"), dict) else s.get("stop"), split)


def _child(seconds: float, live: bool, trace: bool, viewer_nice: int | None, windows_s: float | None,
           rate_hz: float | None) -> None:
    """One run in this process (the server), its numbers as one JSON line for the parent."""
    import mmr_server

    d, counts, (span_s, by_role, worker_sched), trace, stop, split = _run(seconds, live, trace, viewer_nice, windows_s,
                                                                         rate_hz)
    print("RESULT " + json.dumps({"deadlines": d, "stop": stop, "counts": counts, "span_s": span_s, "cpu_s": by_role,
                                  "worker_sched": worker_sched, "trace": trace, "windows": split,
                                  "code": str(Path(mmr_server.__file__).parents[1])}, default=str), flush=True)


def _spawn(seconds: float, live: bool, tree: str | None, trace: bool, viewer: str = "0",
           windows_s: float | None = None, rate_hz: float | None = None) -> dict | None:
    """A run in a fresh interpreter; `tree`: put that source tree first on the path (a baseline)."""
    env = dict(os.environ)
    if tree:
        env["PYTHONPATH"] = os.pathsep.join([tree, *filter(None, [env.get("PYTHONPATH")])])
    cmd = [sys.executable, __file__, "--one", "live" if live else "bare", "--seconds", str(seconds),
           "--viewer-nice", viewer, *(["--trace"] if trace else []),
           *(["--windows", str(windows_s)] if windows_s else []),
           *(["--rate", str(rate_hz)] if rate_hz is not None else [])]
    # cwd too: `python -m mmr_server.trace_worker` puts the working directory first on its path.
    p = subprocess.run(cmd, env=env, cwd=tree or ROOT, capture_output=True, text=True, timeout=seconds * 3 + 240)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    tail = (p.stdout + p.stderr).strip().splitlines()[-3:]
    print(f"    run failed (exit {p.returncode}): {' | '.join(tail)}", flush=True)
    return None


def _main_windows(args) -> None:
    """Each run: the viewer in and out in turns; per run and over all runs, connected against away."""
    print(f"sync_box real time with --live{', traced' if args.trace else ''}, {args.seconds:g} s per run, "
          f"{args.rounds} runs; the viewer connected {args.windows:g} s and away {args.windows:g} s in turn; "
          f"load average at start {os.getloadavg()[0]:.2f}", flush=True)

    def show(c: dict) -> str:
        text = (f"{c['pairs']} window pairs; p50 connected / away {c['on_p50_us']:.0f} / {c['off_p50_us']:.0f} us; "
                f"p99 {c['on_p99_us']:.0f} / {c['off_p99_us']:.0f} us: {c['ratio'] * 100:+.1f} % "
                f"(95 % interval {c['ci'][0] * 100:+.1f} .. {c['ci'][1] * 100:+.1f} %)")
        if "a_a" in c:
            text += (f"; noise floor, gaps against gaps {c['a_a'] * 100:+.1f} % "
                     f"({c['a_a_ci'][0] * 100:+.1f} .. {c['a_a_ci'][1] * 100:+.1f} %)")
        return text

    pooled = []
    for i in range(args.rounds):
        r = _spawn(args.seconds, True, None, args.trace, "0", args.windows, args.rate)
        pairs = (r or {}).get("windows")
        if not pairs:
            print(f"run {i}: {'failed' if r is None else 'no whole window pair'}", flush=True)
            continue
        pooled += pairs
        rates = {t: round(n / args.seconds, 1) for t, n in sorted(r["counts"].items())}
        print(f"run {i}: {show(_compare(pairs))}; fallback {r['deadlines']['fallback_ticks']}; stop {r['stop']}",
              flush=True)
        span_s = r["span_s"]
        if span_s:
            print("    CPU over the run's 10-90 %, % of one core: "
                  + ", ".join(f"{k} {v / span_s * 100:.1f} %" for k, v in sorted(r["cpu_s"].items()))
                  + f"; viewer received per connected s: {rates}", flush=True)
    if pooled:
        print(f"all runs: {show(_compare(pooled))}; target <= +10 %")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--baseline-tree", help="also run `--live` with this source tree's code (e.g. an export "
                    "of the commit before a change), alternating with the others")
    ap.add_argument("--trace", action="store_true", help="every run also records an MCAP trace (the baseline "
                    "is then the trace alone; the trace worker runs in both)")
    ap.add_argument("--diagnose", action="store_true", help="also `--live` with no viewer connected, and with "
                    "the viewer at nice 19: which of the worker and the viewer moves the loop")
    ap.add_argument("--repeat-baseline", action="store_true", help="also a second run without a live view per "
                    "round: its ratio to the first is the noise floor of the comparison")
    ap.add_argument("--windows", type=float, metavar="S", help="instead: in each run (all with --live), the "
                    "viewer connects for S s and leaves for S s in turn; the round trips of the ticks while it "
                    "was connected are compared with those of the gaps, within the run")
    ap.add_argument("--rate", type=float, metavar="HZ", help="the live view's rate per topic "
                    "(mmr-server's --live-rate; default mmr_trace.live.DEFAULT_RATE_HZ)")
    ap.add_argument("--one", choices=("bare", "live"), help=argparse.SUPPRESS)
    ap.add_argument("--viewer-nice", default="0", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        viewer_nice = None if args.viewer_nice == "none" else int(args.viewer_nice)
        _child(args.seconds, args.one == "live", args.trace, viewer_nice, args.windows, args.rate)
        return
    if args.windows:
        _main_windows(args)
        return
    variants = [("no live view", False, None, "0"), ("live + viewer", True, None, "0")]
    if args.baseline_tree:
        variants.append(("live + viewer, baseline tree", True, str(Path(args.baseline_tree).resolve()), "0"))
    if args.repeat_baseline:
        variants.append(("no live view, again", False, None, "0"))
    if args.diagnose:
        variants += [("live, no viewer", True, None, "none"), ("live + viewer at nice 19", True, None, "19")]
    print(f"sync_box real time{', every run traced' if args.trace else ''}, {args.seconds:g} s per run, "
          f"{args.rounds} rounds, variants alternating; "
          f"load average at start {os.getloadavg()[0]:.2f}", flush=True)
    rows: dict[str, list[dict]] = {name: [] for name, *_ in variants}
    for round_i in range(args.rounds):
        # Each round starts with another variant (a rotation): the first run of a round measured
        # slower more often than not, and a fixed order would charge that to one variant.
        order = variants[round_i % len(variants):] + variants[:round_i % len(variants)]
        for name, live, tree, viewer in order:
            r = _spawn(args.seconds, live, tree, args.trace, viewer, rate_hz=args.rate)
            if r is None:
                print(f"{name}: run failed", flush=True)
                continue
            d = r["deadlines"]
            rtt = d["round_trip_state_to_command"]
            rows[name].append((round_i, rtt))
            extra = ""
            if live and r["counts"]:
                rates = {t: round(n / args.seconds, 1) for t, n in sorted(r["counts"].items())}
                extra = f"; viewer received per s: {rates}"
            print(f"{name} [{r['code']}]: rtt p50 {rtt['p50_us']:.0f} us, p99 {rtt['p99_us']:.0f} us, p99.9 "
                  f"{rtt['p99_9_us']:.0f} us; fallback {d['fallback_ticks']}; stop {r['stop']}{extra}", flush=True)
            span_s = r["span_s"]
            share = (", ".join(f"{k} {v / span_s * 100:.1f} %" for k, v in sorted(r["cpu_s"].items()))
                     if span_s else "-")
            line = (f"    CPU over the run's 10-90 % ({span_s:.1f} s), % of one core: {share}; "
                    f"load average {os.getloadavg()[0]:.2f}")
            if live:
                tr = r["trace"] or {}
                line += (f"; worker {r['worker_sched']}; not sent (live only) {tr.get('not_sent_live_only', '-')}, "
                         f"dropped {tr.get('dropped_total', '-')}")
            print(line, flush=True)
    base = rows["no live view"]
    if not base:
        print("no successful run without a live view: no ratio")
        return
    a = statistics.median(x["p99_us"] for _, x in base)
    for name, *_ in variants[1:]:
        if rows[name]:
            b = statistics.median(x["p99_us"] for _, x in rows[name])
            # the same round's runs are neighbours in time: their ratio cancels the machine's drift
            mine = dict(rows[name])
            paired = [mine[i]["p99_us"] / x["p99_us"] - 1 for i, x in base if i in mine]
            print(f"median p99 no live view / {name}: {a:.0f} / {b:.0f} us ({(b / a - 1) * 100:+.1f} %, "
                  f"target <= +10 %; {len(base)} and {len(rows[name])} runs); per round "
                  f"{', '.join(f'{p * 100:+.0f} %' for p in paired)}, median {statistics.median(paired) * 100:+.1f} %")

if __name__ == "__main__":
    main()
