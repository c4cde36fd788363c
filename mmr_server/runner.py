"""One-command runs: a server on loopback, the scenario's emulator process(es), run to the end.

`run_scenario` is what `mmr-server run` does and what the end-to-end tests call: it starts a
`ControlServer` with the scenario as its only group, writes the emulator's configuration (the
scenario's `[emulator]` table plus each robot's initial arm angles), spawns `mmr-emulator`, waits for
the run's result and the emulator's exit, and returns both.

Issue 12: each emulator process is also asked for its plants' true states (`--truth`, a file in the
run's temporary folder, written as the emulator exits). After the run, not on any tick, the
summary gets the true-state figures from it (`summary.add_truth`, lined up by `truth.true_states`:
the code the sweep uses). Without the file (the C++ client, an emulator killed before it wrote it,
a garbled file) the summary's `true_state` says why, and the true_* criteria stay skipped.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from mmr_model.secrets import load_secrets
from protocol import PROTOCOL_VERSION

from . import __version__
from .config import Deployment, GroupConfig, ServerConfig, ServerSettings
from .plan import build_plan
from .scenario import Scenario, load_scenario
from .server import ControlServer, Run, RunResult

__all__ = [
    "RunOutcome",
    "emulator_command",
    "spawn_emulators",
    "emulator_config",
    "emulator_settings",
    "run_scenario",
    "trace_recorder_factory",
    "write_throwaway_secrets",
]

log = logging.getLogger("mmr.run")

_TRACE_FINISH_S = 300.0  # how long a run's trace worker may take to finish the file after the run


@dataclass
class RunOutcome:
    result: RunResult | None
    emulator_returncode: int | None
    wall_s: float
    errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.result is not None and self.result.passed and self.emulator_returncode == 0 and not self.errors


def emulator_settings(**overrides) -> ServerSettings:
    """Server settings for runs against the emulator on this machine (loopback, ephemeral port).

    The real-robot profile (deploy/youbot.toml) stops a group after 3 stale periods (8.4 ms). A
    Python emulator and server sharing a desktop or CI machine without real-time tuning miss that
    now and then (even a bare sleeping thread shows p99.9 lateness of ~3 ms on our 2-core VM), so
    emulator runs allow 10 periods (28 ms) before a safe stop and before the robot's watchdog
    zeroes torque; `mmr-server run --stale-periods 3` restores the strict value. Every robot of a run
    connects from 127.0.0.1 at once (16 in scenarios/formation_ring.toml), so the per-address cap on
    concurrent handshakes is the global one.
    """
    base = {"host": "127.0.0.1", "port": 0, "stale_periods": 10, "command_timeout_periods": 10,
            "fault_timeout_s": 0.25, "max_handshakes_per_peer": 64,
            "auth_attempts_per_peer": 64}
    return ServerSettings(**{**base, **overrides})


def emulator_command() -> list[str]:
    """How to start the bundled emulator: the console script beside this Python, else `-m`."""
    exe = Path(sys.executable).with_name("mmr-emulator")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("mmr-emulator")
    return [found] if found else [sys.executable, "-m", "robot_emulator"]


def emulator_config(scenario: Scenario) -> dict[str, Any]:
    """The emulator's configuration for this scenario (schema mmr-emulator/1)."""
    cfg: dict[str, Any] = {k: v for k, v in scenario.emulator.items() if k != "robots"}
    cfg.setdefault("schema", "mmr-emulator/1")
    robots = {rid: dict(v) for rid, v in scenario.emulator.get("robots", {}).items()}
    for spec in scenario.robots:
        r = robots.setdefault(spec.id, {})
        if spec.initial_arm_rad is not None:
            r.setdefault("initial_arm_rad", list(spec.initial_arm_rad))
        if spec.description != "youbot":  # the emulator reads paths relative to its own file
            r.setdefault("description", str(scenario.resolve(spec.description)))
    cfg["robots"] = robots
    return cfg


def trace_recorder_factory(path_for_run, live_for_run=None, *, live_rate_hz: float | None = None):
    """A `ControlServer` recorder factory: one MCAP trace per run (`path_for_run(run)`, or None for no
    file) and/or a live view (`live_for_run(run)` -> (host, port); `live_rate_hz` per topic, default
    mmr_trace.live.DEFAULT_RATE_HZ), written by a worker process."""

    async def factory(run: Run):
        from .trace_worker import TraceWorker

        plan = run.plan
        path = Path(path_for_run(run)) if path_for_run is not None else None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
        metadata = {
            "protocol_version": str(PROTOCOL_VERSION),
            "software_version": f"mmr-server {__version__}",
            "scenario": plan.scenario.name,
            "group": run.group_name,
            "run": str(run.run_no),
            "mode": run.group.mode.value,
            "period_ns": str(run.period_ns),
            "robot_ids": ",".join(r.robot_id for r in plan.robots),
            "model_hashes": ",".join(f"{r.robot_id}={r.model.model_hash}" for r in plan.robots),
        }
        # Real time: the loop never waits for the worker (past a 64 MiB backlog records are dropped
        # and counted). Lockstep has no deadline to miss, so nothing is ever dropped there.
        return await TraceWorker.start(
            str(path) if path else None, metadata, plan, run.log_handle, realtime=not run.lockstep,
            live=live_for_run(run) if live_for_run is not None else None, live_rate_hz=live_rate_hz,
        )

    return factory


async def _progress(run_getter, n_ticks: int, period_s: float, stream) -> None:
    start = time.monotonic()
    last = -1
    while True:
        await asyncio.sleep(1.0)
        run = run_getter()
        if run is None:
            continue
        done = run.ticks_done
        pct = int(100 * done / max(1, n_ticks)) // 10 * 10  # a line per 10 %
        if pct != last:
            last = pct
            sim = done * period_s
            print(f"  t = {sim:6.1f} s ({pct:3d} %), wall {time.monotonic() - start:5.1f} s", file=stream, flush=True)


def _process_groups(robot_ids: list[str], one_process: bool) -> list[list[str]]:
    return [robot_ids] if one_process else [[rid] for rid in robot_ids]


def truth_path(truth_dir: Path, ids: list[str]) -> Path:
    """Where the emulator process hosting `ids` writes its truth file (named by its first robot)."""
    return truth_dir / f"truth-{ids[0]}.npz"


@contextlib.contextmanager
def shared_cpu(enabled: bool = True):
    """This thread (the server's loop) and every process it starts meanwhile on one CPU, the last one
    it may use; its own CPUs back afterwards. For lockstep, where the server and the robots take
    turns and never run at once: on this 2-core VM a lockstep exchange of two frames costs 78-113 us
    across two CPUs (wake-ups of the other CPU) and 10-16 us on one (`bench_lockstep.py --only
    bare`, under `taskset -c 0`), so the circle runs 2x faster. A no-op when disabled, with one CPU,
    or where affinity cannot be set. The trace worker spreads itself again (trace_worker.main).
    """
    try:
        allowed = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        allowed = set()
    if not enabled or len(allowed) < 2:
        yield
        return
    try:
        os.sched_setaffinity(0, {max(allowed)})
    except OSError:
        yield
        return
    try:
        yield
    finally:
        os.sched_setaffinity(0, allowed)


async def spawn_emulators(
    robot_ids: list[str], base: list[str], mode_args: list[str], *, one_process: bool,
    truth_dir: Path | None = None,
) -> list[asyncio.subprocess.Process]:
    """Start the emulator: one process hosting every robot, or one process per robot.

    Lockstep uses one process: each robot's period (~30 us of plant, benchmarks/bench_lockstep.py)
    is cheaper than the cross-process hand-offs two processes add per tick on a loaded machine.
    Real time uses one per robot, as real robots are separate machines: each robot's sampling does
    not wait for another's on one interpreter lock.

    `truth_dir`: each process writes its plants' true states to `truth_path(truth_dir, its robots)`.
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = []
    for ids in _process_groups(robot_ids, one_process):
        cmd = [*base, *(arg for rid in ids for arg in ("--robot", rid)), *mode_args]
        if truth_dir is not None:
            cmd += ["--truth", str(truth_path(truth_dir, ids))]
        log.info("starting the emulator: %s", " ".join(cmd))
        procs.append(await asyncio.create_subprocess_exec(*cmd, env=env))
    return procs


CPP_CLIENT = Path(__file__).resolve().parents[1] / "robot_client" / "build" / "mmr-robot-client-sim"


async def spawn_cpp_clients(
    plan, host: str, port: int, secrets_path: Path, tmp: Path, *, lockstep: bool
) -> list[asyncio.subprocess.Process]:
    """Start the C++ robot client's `sim` backend (robot_client/), one process per robot, on the
    plant exported from each robot's description. It has none of the emulator's realism knobs."""
    exe = Path(os.environ.get("MMR_CPP_CLIENT", CPP_CLIENT))
    if not exe.is_file():
        raise FileNotFoundError(f"{exe}: build the C++ client first (cmake -S robot_client -B robot_client/build "
                                f"&& cmake --build robot_client/build), or set MMR_CPP_CLIENT")
    export = Path(__file__).resolve().parents[1] / "robot_client" / "tools" / "export_plant.py"
    procs = []
    for r in plan.robots:
        plant = tmp / f"{r.robot_id}.plant"
        desc = plan.scenario.robots[plan.index(r.robot_id)].description
        extra = [] if desc == "youbot" else ["--description", str(plan.scenario.resolve(desc))]
        done = await asyncio.create_subprocess_exec(sys.executable, str(export), *extra, str(plant))
        if await done.wait() != 0:
            raise RuntimeError(f"exporting the plant of robot {r.robot_id} failed")
        cmd = [str(exe), "--connect", f"{host}:{port}", "--robot-id", r.robot_id, "--plant", str(plant),
               "--lockstep" if lockstep else "--realtime", "--secret-file", str(secrets_path),
               "--initial-arm", ",".join(repr(float(v)) for v in r.initial_arm_rad), "--quiet"]
        log.info("starting the C++ client: %s", " ".join(cmd))
        procs.append(await asyncio.create_subprocess_exec(*cmd))
    return procs


async def run_scenario(
    scenario_path: str | Path,
    *,
    lockstep: bool = True,
    trace_path: str | Path | None = None,
    live: tuple[str, int] | None = None,
    live_rate_hz: float | None = None,
    emulator_cmd: list[str] | None = None,
    extra_emulator_args: list[str] | None = None,
    settings: ServerSettings | None = None,
    timeout_s: float | None = None,
    progress_stream=None,
    one_emulator_process: bool | None = None,
    client: str = "python",
    truth: bool = True,
    share_cpu: bool | None = None,
) -> RunOutcome:
    """Run one scenario against spawned emulator process(es) over real sockets on loopback.

    `share_cpu` (default: in lockstep): the server's thread and the robots' processes on one CPU for
    the run (`shared_cpu`); the server's thread gets its CPUs back at the end.

    `one_emulator_process`: host every robot in one emulator process (default in lockstep) or one
    process per robot (default in real time); see `spawn_emulators`. `truth`: ask the emulator for
    its plants' true states and judge the run on them too (see the module's docstring).
    """
    t_start = time.monotonic()
    scenario = load_scenario(scenario_path)
    plan = build_plan(scenario)
    for w in plan.warnings:
        log.warning("scenario %s: %s", scenario.name, w)
    settings = settings or emulator_settings()
    tmp_dir = tempfile.TemporaryDirectory(prefix="mmr-run-")
    tmp = tmp_dir.name
    # Protocol 1.1 authentication end to end: a throwaway secret per robot, in a file only we may
    # read (the server requires auth; the emulators get the file with --secret-file).
    secrets_path = write_throwaway_secrets(Path(tmp) / "secrets.toml", [r.robot_id for r in plan.robots])
    settings = settings.model_copy(update={"secrets_file": str(secrets_path), "require_auth": True})
    cfg = ServerConfig.model_validate(
        {
            "schema": "mmr-server/1",
            "server": settings.model_dump(),
            "groups": [
                GroupConfig(
                    name=scenario.name, scenario=str(scenario_path), mode="lockstep" if lockstep else "realtime",
                    repeat=False,
                ).model_dump()
            ],
        }
    )
    deployment = Deployment(cfg, {scenario.name: plan}, str(scenario_path), load_secrets(secrets_path))
    factory = None
    if trace_path or live:
        factory = trace_recorder_factory((lambda run: trace_path) if trace_path else None,
                                         (lambda run: live) if live else None, live_rate_hz=live_rate_hz)
    server = ControlServer(deployment, recorder_factory=factory)
    host, port = await server.start(host="127.0.0.1", port=0)
    errors: list[str] = []
    result: RunResult | None = None
    with tmp_dir, shared_cpu(lockstep if share_cpu is None else share_cpu):
        cfg_path = Path(tmp) / "emulator.toml"
        cfg_path.write_text(tomli_w.dumps(_toml_safe(emulator_config(scenario))))
        base = [*(emulator_cmd or emulator_command()), "--connect", f"{host}:{port}", "--secret-file",
                str(secrets_path)]
        mode_args = [
            "--lockstep" if lockstep else "--realtime", "--config", str(cfg_path), *(extra_emulator_args or [])
        ]
        ids = [r.robot_id for r in plan.robots]
        truth_files: list[Path] = []
        if client == "cpp":
            procs = await spawn_cpp_clients(plan, host, port, secrets_path, Path(tmp), lockstep=lockstep)
        else:
            one = lockstep if one_emulator_process is None else one_emulator_process
            truth_dir = Path(tmp) if truth else None
            if truth_dir is not None:
                truth_files = [truth_path(truth_dir, g) for g in _process_groups(ids, one)]
            procs = await spawn_emulators(ids, base, mode_args, one_process=one, truth_dir=truth_dir)
        group = server.core.groups[scenario.name]
        prog = None
        if progress_stream is not None:
            prog = asyncio.create_task(_progress(lambda: group.run, plan.n_ticks, plan.period_s, progress_stream))
        all_exited = asyncio.ensure_future(asyncio.gather(*(p.wait() for p in procs)))
        run_done = asyncio.create_task(server.next_result())
        codes: list[int] | None = None
        try:
            done, _ = await asyncio.wait({all_exited, run_done}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
            if run_done in done:
                result = run_done.result()
                try:
                    codes = await asyncio.wait_for(asyncio.shield(all_exited), timeout=15.0)
                except TimeoutError:
                    errors.append("the emulator did not exit within 15 s after the run")
            elif all_exited in done:
                codes = all_exited.result()
                # The emulators left first: the server ends the run at once (complete, or a safe stop for
                # the disconnect); its result then waits for the trace worker to finish the file.
                grace_s = settings.stop_timeout_s + 1 + (_TRACE_FINISH_S if trace_path or live else 0)
                try:
                    result = await asyncio.wait_for(asyncio.shield(run_done), timeout=grace_s)
                except TimeoutError:
                    errors.append(f"the emulator exited with status {codes} before the run could start or end")
            else:
                errors.append(f"no result within {timeout_s} s")
        finally:
            if prog is not None:
                prog.cancel()
            run_done.cancel()
            for p in procs:
                if p.returncode is None:
                    p.kill()
                    await p.wait()
            if codes is None:
                codes = [p.returncode for p in procs]
            await server.close()
        rc = next((c for c in codes if c != 0), 0)
        if result is not None:
            why = ("the C++ robot client reports no true state" if client == "cpp"
                   else None if truth else "not asked for (run_scenario(truth=False))")
            _judge_on_truth(result, scenario, plan, truth_files, why)
    if rc not in (0, None) and result is not None:
        errors.append(f"the emulator exited with status {rc}")
    return RunOutcome(result, rc, time.monotonic() - t_start, errors)


def _judge_on_truth(result: RunResult, scenario: Scenario, plan, files: list[Path], why_not: str | None) -> None:
    """Add the true-state figures to the run's summary from the emulator's truth file(s), or say why not."""
    from .summary import add_truth, no_truth
    from .truth import TruthFileError, load_true_states

    if why_not is not None:
        no_truth(result.summary, why_not)
        return
    try:
        add_truth(result.summary, result.log, scenario, load_true_states(plan, result.log, files))
    except TruthFileError as err:
        log.warning("no true-state figures for %s: %s", scenario.name, err)
        no_truth(result.summary, f"the emulator's truth file is unusable: {err}")


def write_throwaway_secrets(path: Path, robot_ids: list[str]) -> Path:
    """A fresh 32-byte secret per robot in a secrets file (SPEC 14.7) created with mode 0600."""
    lines = [f'"{rid}" = "{os.urandom(32).hex()}"' for rid in robot_ids]
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)  # never readable by others, not even briefly
    with os.fdopen(fd, "w") as f:
        f.write("# throwaway secrets for one `mmr-server run`\n" + "\n".join(lines) + "\n")
    return path


def _toml_safe(obj):
    """tomli-w writes inf as `inf`; make sure nothing else non-TOML (None) sneaks in."""
    if isinstance(obj, dict):
        return {k: _toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list | tuple):
        return [_toml_safe(v) for v in obj]
    if isinstance(obj, float) and math.isnan(obj):
        raise ValueError("NaN in the emulator configuration")
    return obj
