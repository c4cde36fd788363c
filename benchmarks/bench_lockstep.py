"""Lockstep runs end to end (issue 11): wall time and the ratio to simulated time, the box pair with
one emulator process for both robots against one process per robot, and the circle; beside them a
bare lockstep exchange, the floor that the two processes' wake-ups and loopback TCP set.

Each run is `mmr-server run --lockstep` minus the CLI (mmr_server.runner.run_scenario on the CLI's
loop, uvloop when installed: server on loopback, emulator subprocess(es), real sockets). One run per
variant, interleaved; the machine is shared, so read the ratios between variants of the same run of
this script, not the absolute times. The summaries of both pair variants must be equal (the
emulator's plants are the same either way). CPU is the server's (this process) and the emulators'
(children) user + system time over the whole run, start-up included.

The bare exchange: this process (uvloop) and one child process (uvloop) hold N loopback TCP
connections; per tick the parent writes a Command-sized frame (173 B) on each, the child answers
each with a State-sized frame (163 B), and the next tick starts when all N answers are in. No
decoding, no control step, no plant: what is left of a lockstep tick when the work is free.

In process (--only sim): the closed loop in one process, plan included, no protocol and no sockets
(mmr_server.sim.simulate, which the tests run and the socket path is tested equal to bit for bit),
and a sweep draw's loop (`mmr-server sweep`: the emulator's sans-IO cores fed Command objects).

In memory (--only memory): the real adapter, server core and emulator sessions in this one process,
their transports replaced by a queue of bytes: no sockets, no event loop wake-ups, no second
process. Its CPU per tick is the Python (and compiled) work of a lockstep tick alone; the end-to-end
CPU minus this is what the sockets, the loops and the process switches cost.

To compare with another checkout (e.g. `git archive main | tar -x -C /tmp/main`), run this script
with PYTHONPATH=/tmp/shim:/tmp/main, /tmp/shim holding a sitecustomize.py that drops the editable
install's finder (`sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in
type(f).__module__]`), which otherwise takes precedence over PYTHONPATH; the emulator subprocesses
inherit it.

Run: .venv/bin/python benchmarks/bench_lockstep.py [--only sync|circle|bare|memory|sim] [--duration-s S]
     [--client python|cpp]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import resource
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mmr_server.runner import run_scenario
from mmr_server.scenario import load_scenario
from mmr_server.summary import json_ready

ROOT = Path(__file__).resolve().parents[1]
COMMAND_FRAME = b"\x00\x00\x00\xa9" + bytes(169)  # the sizes of protocol/'s Command and State, n_m = 5
STATE_FRAME = b"\x00\x00\x00\x9f" + bytes(159)


def _loop_factory():
    try:
        import uvloop
    except ImportError:
        return None
    return uvloop.new_event_loop


def _load() -> str:
    return "load average " + ", ".join(f"{x:.1f}" for x in os.getloadavg())


def _shortened(path: Path, duration_s: float | None, tmp: Path) -> Path:
    if duration_s is None:
        return path
    text = path.read_text()
    scenario = load_scenario(path)
    out = tmp / path.name
    out.write_text(text.replace(f"duration_s = {scenario.duration_s}", f"duration_s = {duration_s}", 1))
    return out


def _cpu_s(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def _run(path: Path, one: bool | None, client: str = "python") -> tuple[float, float, float, float, int, dict]:
    cpu0 = (_cpu_s(resource.RUSAGE_SELF), _cpu_s(resource.RUSAGE_CHILDREN))
    with asyncio.Runner(loop_factory=_loop_factory()) as runner:
        outcome = runner.run(run_scenario(path, lockstep=True, one_emulator_process=one, client=client))
    server_cpu = _cpu_s(resource.RUSAGE_SELF) - cpu0[0]
    emulator_cpu = _cpu_s(resource.RUSAGE_CHILDREN) - cpu0[1]
    if outcome.result is None or outcome.emulator_returncode != 0 or outcome.errors:
        raise SystemExit(f"{path.name}: run failed: {outcome.errors}")
    # The run itself: first tick to last (tick intervals), without process start-up and handshakes.
    run_s = float(np.nansum(outcome.result.timing.interval)) / 1e9
    ticks = int(outcome.result.summary["deadlines"]["ticks"])
    return outcome.wall_s, run_s, server_cpu, emulator_cpu, ticks, json_ready(outcome.result.summary)


def _figures(summary: dict) -> str:
    """The summary without its timing parts, for comparing two runs (and without the true state's
    `source`, which names one truth file or several: one emulator process or one per robot)."""
    s = {k: v for k, v in summary.items() if k not in ("wall_s", "deadlines", "timing", "seconds")}
    if isinstance(s.get("true_state"), dict):
        s["true_state"] = {k: v for k, v in s["true_state"].items() if k != "source"}
    return json.dumps(s, sort_keys=True)


def _line(name: str, sim_s: float, total_s: float, run_s: float, server_cpu: float, emulator_cpu: float,
          ticks: int) -> str:
    return (f"{name}: run {run_s:6.2f} s wall ({sim_s / run_s:5.1f}x real time, {1e6 * run_s / ticks:5.0f} us/tick), "
            f"with start-up {total_s:6.2f} s ({sim_s / total_s:5.1f}x); CPU server {server_cpu:5.2f} s, "
            f"emulator(s) {emulator_cpu:5.2f} s; {_load()}")


# ------------------------------------------------------------------------------- the bare exchange


def _bare_robots(port: int, n: int) -> None:
    """Child process: n connections, each answering every Command-sized frame with a State-sized one."""

    class Robot(asyncio.Protocol):
        def connection_made(self, t):
            t.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.t, self.buf = t, 0

        def data_received(self, data):
            self.buf += len(data)
            while self.buf >= len(COMMAND_FRAME):
                self.buf -= len(COMMAND_FRAME)
                self.t.write(STATE_FRAME)

        def connection_lost(self, exc):
            done.set()

    async def main():
        global done
        loop = asyncio.get_running_loop()
        done = asyncio.Event()
        for _ in range(n):
            await loop.create_connection(Robot, "127.0.0.1", port)
        await done.wait()

    with asyncio.Runner(loop_factory=_loop_factory()) as runner:
        runner.run(main())


async def _bare_exchange(n_robots: int, n_ticks: int) -> tuple[float, float, float]:
    """(wall s, this process's CPU s, the child's CPU s) for n_ticks bare lockstep ticks of n_robots."""
    loop = asyncio.get_running_loop()
    peers: list = []
    joined = loop.create_future()
    state = {"answers": 0, "tick": 0, "t0": 0.0}
    finished = loop.create_future()

    def tick() -> None:
        state["answers"] = 0
        for p in peers:
            p.t.write(COMMAND_FRAME)

    class Server(asyncio.Protocol):
        def connection_made(self, t):
            t.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.t, self.buf = t, 0
            peers.append(self)
            if len(peers) == n_robots:
                joined.set_result(None)

        def data_received(self, data):
            self.buf += len(data)
            while self.buf >= len(STATE_FRAME):
                self.buf -= len(STATE_FRAME)
                state["answers"] += 1
            if state["answers"] == n_robots:
                state["tick"] += 1
                if state["tick"] == n_ticks:
                    finished.set_result(time.perf_counter() - state["t0"])
                else:
                    tick()

    srv = await loop.create_server(Server, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    child = mp.get_context("spawn").Process(target=_bare_robots, args=(port, n_robots), daemon=True)
    child.start()
    await asyncio.wait_for(joined, 60.0)
    cpu0 = _cpu_s(resource.RUSAGE_SELF)
    child_cpu0 = _child_cpu_s(child.pid)
    state["t0"] = time.perf_counter()
    tick()
    wall = await asyncio.wait_for(finished, 600.0)
    cpu = _cpu_s(resource.RUSAGE_SELF) - cpu0
    child_cpu = _child_cpu_s(child.pid) - child_cpu0
    for p in peers:
        p.t.close()
    srv.close()
    child.join(10.0)
    return wall, cpu, child_cpu


def _child_cpu_s(pid: int) -> float:
    """A running child's user + system CPU seconds (/proc/PID/stat fields 14 and 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _bare(n_robots: int, n_ticks: int) -> None:
    with asyncio.Runner(loop_factory=_loop_factory()) as runner:
        wall, cpu, child_cpu = runner.run(_bare_exchange(n_robots, n_ticks))
    print(f"bare lockstep exchange, {n_robots} connections, {n_ticks} ticks: {1e6 * wall / n_ticks:5.0f} us/tick wall "
          f"({n_ticks * 0.0028 / wall:5.1f}x real time at 2.8 ms), CPU {1e6 * cpu / n_ticks:4.0f} us/tick here + "
          f"{1e6 * child_cpu / n_ticks:4.0f} us/tick in the child; {_load()}", flush=True)


# ------------------------------------------------------------------------------------- in memory


class _QueueTransport:
    """A transport whose writes go into the in-memory pump's queue, for `deliver` on the other side."""

    def __init__(self, queue, deliver, peer) -> None:
        self._queue, self._deliver, self._peer = queue, deliver, peer
        self._closing = False

    def write(self, data) -> None:
        self._queue.append((self._deliver, bytes(data)))

    def get_write_buffer_size(self) -> int:
        return 0

    def get_extra_info(self, key, default=None):
        return self._peer if key == "peername" else default

    def is_closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        self._closing = True

    abort = close

    def can_write_eof(self) -> bool:
        return False


async def _in_memory(path: Path) -> tuple[int, float, float]:
    """(ticks, CPU s, summary CPU s) of one lockstep run with both sides in this process."""
    from collections import deque

    from mmr_server import core as server_core
    from mmr_server.config import Deployment, GroupConfig, ServerConfig
    from mmr_server.plan import build_plan
    from mmr_server.runner import emulator_config, emulator_settings
    from mmr_server.server import ControlServer, _RobotProtocol
    from robot_emulator.config import parse_config
    from robot_emulator.runner import capabilities_for, resolve_all
    from robot_emulator.session import RobotSession, _Wire

    scenario = load_scenario(path)
    plan = build_plan(scenario)
    cfg = ServerConfig.model_validate({
        "schema": "mmr-server/1", "server": emulator_settings().model_dump(),
        "groups": [GroupConfig(name=scenario.name, scenario=str(path), mode="lockstep", repeat=False).model_dump()],
    })
    server = ControlServer(Deployment(cfg, {scenario.name: plan}, str(path), None))
    setups = resolve_all(parse_config(emulator_config(scenario), base_dir=path.parent),
                         [r.robot_id for r in plan.robots])
    loop = asyncio.get_running_loop()
    queue: deque = deque()
    sessions = []
    for i, setup in enumerate(setups):
        session = RobotSession(setup, "127.0.0.1", 1, capabilities_for("lockstep"))
        session._loop, session._done = loop, loop.create_future()
        side, wire = _RobotProtocol(server), _Wire(session)
        side.connection_made(_QueueTransport(queue, wire.data_received, ("127.0.0.1", 10000 + i)))
        wire.connection_made(_QueueTransport(queue, side.data_received, None))
        sessions.append(session)
    # The summary (computed once, after the goodbyes) is not a tick's work: timed apart.
    result, summary_cpu = server_core.ServerCore.result, [0.0]

    def timed_result(core, run):
        c0 = time.process_time()
        try:
            return result(core, run)
        finally:
            summary_cpu[0] += time.process_time() - c0

    server_core.ServerCore.result = timed_result
    try:
        cpu0 = time.process_time()
        idle = 0
        while idle < 3:  # until nothing is queued and a few passes of the loop add nothing
            while queue:
                deliver, data = queue.popleft()
                deliver(data)
                idle = 0
            await asyncio.sleep(0)
            idle += 0 if queue else 1
        cpu = time.process_time() - cpu0 - summary_cpu[0]
    finally:
        server_core.ServerCore.result = result
    if not all(s.finished for s in sessions) or not server.results:
        raise SystemExit(f"{path.name}: the in-memory run did not finish")
    return int(server.results[0].summary["deadlines"]["ticks"]), cpu, summary_cpu[0]


def _memory(path: Path, label: str) -> None:
    with asyncio.Runner(loop_factory=_loop_factory()) as runner:
        ticks, cpu, summary_cpu = runner.run(_in_memory(path))
    print(f"{label} in memory (no sockets, one process): CPU {1e6 * cpu / ticks:5.0f} us/tick over {ticks} ticks "
          f"(summary {summary_cpu:.2f} s apart); {_load()}", flush=True)


# ----------------------------------------------------------------------------- the in-process loop


def _in_process(path: Path, label: str) -> None:
    """The lockstep loop of a study (mmr-server sweep, the tests): plan, closed loop, summary figures
    in this process (mmr_server.sim.simulate), the same numbers as over the sockets, no protocol."""
    from mmr_server.plan import build_plan
    from mmr_server.sim import simulate
    from mmr_server.sweep import run_lockstep_local

    scenario = load_scenario(path)
    t0 = time.perf_counter()
    plan = build_plan(scenario)
    t1 = time.perf_counter()
    simulate(plan)
    t2 = time.perf_counter()
    run_lockstep_local(scenario, build_plan(scenario))
    t3 = time.perf_counter()
    sim_s = scenario.duration_s
    print(f"{label} in process (mmr_server.sim.simulate): {t2 - t0:6.2f} s wall ({sim_s / (t2 - t0):5.1f}x real "
          f"time) = plan {t1 - t0:5.2f} s + loop {t2 - t1:5.2f} s ({1e6 * (t2 - t1) / plan.n_ticks:4.0f} us/tick); "
          f"a sweep's draw (emulator cores in process, plan included, run_lockstep_local) {t3 - t2:6.2f} s "
          f"({sim_s / (t3 - t2):5.1f}x); {_load()}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=["sync", "circle", "bare", "memory", "sim"])
    ap.add_argument("--duration-s", type=float, default=None, help="shorten the scenarios (default: as written)")
    ap.add_argument("--bare-ticks", type=int, default=5000, help="ticks of the bare exchange (default 5000)")
    ap.add_argument("--client", choices=("python", "cpp"), default="python",
                    help="sync/circle: the robot side, the Python emulator (default) or the C++ robot client's "
                         "sim backend (robot_client/build, as `mmr-server run --client cpp`)")
    ap.add_argument("--pair-variants", action="store_true",
                    help="sync: also one emulator process per robot (default: one process for the pair, as "
                         "`mmr-server run` does)")
    args = ap.parse_args()
    if args.only in (None, "bare"):
        _bare(2, args.bare_ticks)
        _bare(1, args.bare_ticks)
    with tempfile.TemporaryDirectory() as tmp:
        if args.only in (None, "sim"):
            for name in ("sync_box", "tracking_circle"):
                path = _shortened(ROOT / "scenarios" / f"{name}.toml", args.duration_s, Path(tmp))
                _in_process(path, f"{name} {load_scenario(path).duration_s:g} s")
        if args.only in (None, "memory"):
            for name in ("sync_box", "tracking_circle"):
                path = _shortened(ROOT / "scenarios" / f"{name}.toml", args.duration_s or 10.0, Path(tmp))
                _memory(path, f"{name} {load_scenario(path).duration_s:g} s")
        if args.only in (None, "sync"):
            path = _shortened(ROOT / "scenarios" / "sync_box.toml", args.duration_s, Path(tmp))
            sim_s = load_scenario(path).duration_s
            variants = [("one process for the pair", True)]
            if args.pair_variants:
                variants.append(("one process per robot", False))
            rows = []
            for label, one in variants:
                total_s, run_s, server_cpu, emulator_cpu, ticks, summary = _run(path, one, args.client)
                rows.append((label, run_s, summary))
                print(_line(f"sync_box {sim_s:g} s, {label}", sim_s, total_s, run_s, server_cpu, emulator_cpu, ticks),
                      flush=True)
            if len(rows) == 2:
                same = _figures(rows[0][2]) == _figures(rows[1][2])
                ratio = rows[0][1] / rows[1][1]
                print(f"  summaries equal between the two: {same}; one/two run-time ratio {ratio:.2f}")
        if args.only in (None, "circle"):
            path = _shortened(ROOT / "scenarios" / "tracking_circle.toml", args.duration_s, Path(tmp))
            sim_s = load_scenario(path).duration_s
            total_s, run_s, server_cpu, emulator_cpu, ticks, _ = _run(path, None, args.client)
            print(_line(f"tracking_circle {sim_s:g} s", sim_s, total_s, run_s, server_cpu, emulator_cpu, ticks),
                  flush=True)


if __name__ == "__main__":
    sys.exit(main())
