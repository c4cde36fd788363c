"""The server's sans-IO core: connections, groups and runs as a state machine driven by bytes and times.

Like aioquic's `QuicConnection` and h11's `Connection`, nothing here touches a socket, a clock, a
thread or a file. The adapter (`server.py`) feeds it

    connect(peer, now_ns) -> cid        receive_data(cid, data, now_ns)      connection_lost(cid, now_ns)
    on_timer(now_ns)                     trace_opened(group, recorder, now_ns)  shutdown(reason, now_ns)

and after each call writes what `take_outputs()` returns (`Send`, `Close`, `Log`, `OpenTrace`,
`RunStarted`, `RunEnded`) and arms one timer at `next_timer_ns()`. Every decoded message goes
through one handler (`on_hello`, `on_state`, `on_fault`, `on_bye`, `on_error`), every silence
through `on_timer`: the handshake timeout, a robot's stale State (a `protocol.Watchdog` per robot),
the lockstep timeout, the real-time fallback deadline and the stop timeout.

Real-time ticks are driven by the States (DESIGN.md, revised): a group ticks as soon as every robot
has delivered its State for the period (a State's period is its robot-clock stamp counted in periods from
the run's first State, so the robots' own clocks keep the period); a deadline `margin` after the period's first
State is only the fallback, ticking with the freshest States and counting each late robot. Lockstep
ticks when every State of the step has arrived, exactly as the in-process loop does.

The optional `clock` (monotonic ns) only measures where a tick's time goes (decode, control,
encode, the State-to-Command round trip); the logic never reads it, so tests pass a virtual one.
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

import numpy as np

from mmr_model.measurement import measurement_from_state, measurement_size
from protocol import (
    AUTH_VERSIONS,
    NEED_DATA,
    SUPPORTED_VERSIONS,
    Auth,
    Bye,
    Command,
    Connection,
    ConnectionClosed,
    Error,
    ErrorCode,
    Fault,
    Hello,
    LocalProtocolError,
    Mode,
    ProtocolError,
    Reject,
    RemoteProtocolError,
    Role,
    SessionState,
    Start,
    State,
    StateFlag,
    Stop,
    Watchdog,
    WatchdogStatus,
    Welcome,
    negotiate,
)

from . import __version__
from .auth import Authenticator
from .config import Deployment, GroupConfig, ServerSettings
from .group import GroupController, GroupFault, fill_derived
from .logsafe import escape_log_field
from .plan import GroupPlan
from .summary import summarize
from .timing import TimingLog, distribution

__all__ = [
    "Close",
    "Log",
    "OpenTrace",
    "Run",
    "RunEnded",
    "RunResult",
    "RunStarted",
    "RunState",
    "Send",
    "ServerCore",
    "StopCause",
]

SOFTWARE = f"mmr-server {__version__}"
_LOCKSTEP_TIMER_GRID_NS = 1 << 26
_PRE_RUN_FRAMES = 2000  # frames kept per session before its run's trace opens (handshake, monitoring)
# Flags worth one log line per run when a robot first reports them (SIMULATED, STOPPING are expected).
_NOTEWORTHY_FLAGS = int(
    StateFlag.WATCHDOG_ZERO_TORQUE | StateFlag.TORQUE_CLAMPED | StateFlag.FAULT_PENDING | StateFlag.ESTOP
    | StateFlag.JOINT_LIMIT
)


class RunState(Enum):
    STARTING = "starting"  # waiting for the trace to open
    RUNNING = "running"
    STOPPING = "stopping"  # Stop sent, waiting for the robots' goodbyes
    DONE = "done"


class StopCause(StrEnum):
    """Why a run ended: the wire's stop codes, plus the causes only the server sees."""

    SCENARIO_COMPLETE = ErrorCode.SCENARIO_COMPLETE.value
    STATE_STALE = ErrorCode.STATE_STALE.value
    CONTROLLER_FAULT = ErrorCode.CONTROLLER_FAULT.value
    SERVER_SHUTDOWN = ErrorCode.SERVER_SHUTDOWN.value
    OPERATOR_STOP = ErrorCode.OPERATOR_STOP.value
    CONNECTION_LOST = "CONNECTION_LOST"  # no Stop can reach that robot; the others get GROUP_STOP
    ROBOT_FAULT = "ROBOT_FAULT"  # the robot's Fault code goes in the summary instead
    PROTOCOL_ERROR = "PROTOCOL_ERROR"  # the error's own code goes in the summary instead


# ------------------------------------------------------------------------------------ outputs


@dataclass(frozen=True, slots=True)
class Send:
    cid: int
    data: bytes


@dataclass(frozen=True, slots=True)
class Close:
    cid: int
    abort: bool = False  # drop unsent bytes (a peer that does not read must not hold the close)


@dataclass(frozen=True, slots=True)
class Log:
    level: int  # a `logging` level
    message: str


@dataclass(frozen=True, slots=True)
class OpenTrace:
    """Open the run's trace recorder, then call `trace_opened(group, recorder or None, now_ns)`."""

    run: Run


@dataclass(frozen=True, slots=True)
class RunStarted:
    run: Run


@dataclass(frozen=True, slots=True)
class RunEnded:
    """The run is over and every robot has left. The adapter, after writing the outputs before this
    one (the last goodbyes), takes `core.result(run)`, finishes the trace and delivers the result."""

    run: Run


@dataclass
class RunResult:
    """What a run produced: its summary (JSON-ready), the controller's log and the timing log."""

    group: str
    run_no: int
    summary: dict[str, Any]
    log: Any
    timing: TimingLog

    @property
    def passed(self) -> bool:
        return bool(self.summary.get("passed"))


# ------------------------------------------------------------------------------------ state


@dataclass(eq=False)
class _Session:
    cid: int
    peer: str
    conn: Connection
    connected_ns: int
    robot_id: str | None = None
    group: _Group | None = None
    run: Run | None = None
    index: int = -1  # the robot's index in its group's plan
    meas: np.ndarray | None = None  # freshest State, in the measurement layout
    state_seq: int = -1
    state_stamp_ns: int = 0
    state_count: int = 0
    state_rx_ns: int = 0
    decode_ns: int = 0
    cmd_seq: int = 0
    flags_seen: int = 0
    closed: bool = False
    handshaking: bool = False  # counted against the handshake caps
    faults: int = 0  # Faults received (only the first is logged and acted on)
    stop_deadline_ns: int | None = None
    pre_run_frames: list[tuple[str, int, bytes]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.robot_id or f"<{self.peer}>"


@dataclass(eq=False)
class _Group:
    cfg: GroupConfig
    plan: GroupPlan
    mode: Mode
    sessions: dict[str, _Session] = field(default_factory=dict)
    run: Run | None = None
    runs_started: int = 0
    closed_for_runs: bool = False


class Run:
    """One execution of a group's scenario, from Start to the last robot's goodbye."""

    def __init__(self, core: ServerCore, group: _Group, sessions: list[_Session], run_no: int):
        self.core = core
        self.group = group
        self.plan = group.plan
        self.sessions = sessions
        self.run_no = run_no
        self.lockstep = group.mode is Mode.LOCKSTEP
        self.period_ns = self.plan.period_ns
        self.n_ticks = self.plan.n_ticks
        self.log_handle, alloc = core._log_alloc(self.plan)
        self.controller = GroupController(self.plan, alloc=alloc)
        self.timing = TimingLog(self.n_ticks, len(sessions))
        self.meas = [s.meas for s in sessions]
        self.state = RunState.STARTING
        self.stop_reason: dict[str, Any] | None = None
        self.ticks_done = 0
        self.next_tick = 0
        self.recorder = None
        # What the recorder takes (see trace_opened): a live view alone takes no frames and a tick
        # per 1/rate, and saying so here keeps the refused work off the tick.
        self.record_frames = False
        self.tick_due: Callable[[int], bool] | None = None
        self.flags_logged = [0] * len(sessions)
        self.state_bound = [r.state_bound.tolist() for r in self.plan.robots]  # per State: see _implausible
        n = len(sessions)
        # Real time: each robot's clock mapped onto the server's (server time - stamp, the smallest
        # seen, rising slowly so drift is followed), and the server time at which period 0 began.
        self.clock_offset = [0] * n
        self.t0_ns = 0
        self.period_of = [-1] * n  # real time: the period of each robot's freshest State
        self.base_count = [0] * n  # lockstep: States before tick 0's
        settings = core.settings
        stale_ns = settings.stale_periods * self.period_ns
        self.watchdogs = [Watchdog(stale_ns, stale_ns) for _ in sessions]
        self.margin_ns = round(settings.realtime_margin_periods * self.period_ns)
        self.deadline_ns: int | None = None  # real time: the fallback tick of period next_tick
        self.first_rx_ns: int | None = None  # when period next_tick's first State arrived
        self.progress_ns = 0  # lockstep: the last State that moved the run
        self.fallback_ticks = 0
        self.late_states = [0] * n  # per robot: fallback ticks that went without its State
        self.skipped_periods = 0
        self.result: RunResult | None = None
        self.max_lag = settings.max_command_lag_periods
        # Connection quality (FRI-style levels) per robot: States by command lag 0, 1, ..., max_lag + 1.
        self.quality = [[0] * (self.max_lag + 2) for _ in sessions]
        self._last_start_ns = 0
        for s in sessions:  # from now on their faults and goodbyes are this run's
            s.run = self

    @property
    def group_name(self) -> str:
        return self.group.cfg.name

    def event(self, level: str, robot_id: str | None, code: str, text: str, now_ns: int) -> None:
        if self.recorder is not None:
            self.recorder.event(now_ns + self.core.wall_offset_ns, level, robot_id, str(code), text)


# ------------------------------------------------------------------------------------ the core


class ServerCore:
    """Every connection, group and run of one server; see the module docstring for the interface."""

    def __init__(
        self,
        deployment: Deployment,
        *,
        tracing: bool = False,
        clock: Callable[[], int] | None = None,
        wall_offset_ns: int = 0,
        log_alloc: Callable[[GroupPlan], tuple[Any, Any]] | None = None,
        authenticator: Authenticator | None = None,
    ):
        self.deployment = deployment
        self.settings: ServerSettings = deployment.config.server
        self.tracing = tracing
        self._clock = clock or (lambda: 0)
        self.wall_offset_ns = wall_offset_ns  # wall clock - monotonic, for trace capture times
        self._log_alloc = log_alloc or (lambda plan: (None, np.full))
        # With secrets the server speaks 1.0..1.1 and challenges the robots the Authenticator protects.
        self.authn = authenticator
        self._versions = AUTH_VERSIONS if authenticator is not None else SUPPORTED_VERSIONS
        self.groups = {
            g.name: _Group(g, deployment.plans[g.name], Mode.LOCKSTEP if g.mode == "lockstep" else Mode.REALTIME)
            for g in deployment.config.groups
        }
        self._owner = {r.robot_id: name for name, p in deployment.plans.items() for r in p.robots}
        # Load (on a fresh machine: compile) the control step's kernels now, before any robot is
        # served: done at a run's start it would stall that run's first periods for seconds.
        for plan in deployment.plans.values():
            GroupController(plan)
        self.sessions: dict[int, _Session] = {}
        self._next_cid = 0
        self._out: list = []
        self._timers: list[tuple[int, int, int]] = []  # (t_ns, cid, kind): handshake / stop deadlines
        self._hash_warned: set[str] = set()
        self._rt_check: Run | None = None  # the real-time run a State just moved (see receive_data)
        self._handshaking = 0  # sessions not yet past Welcome (or refused)
        self._handshaking_by_host: dict[str, int] = {}
        self.refused_connections = 0
        self._refusal_logged_ns = -(1 << 62)
        self.accepting = True

    # -- inputs ------------------------------------------------------------------------------

    def connect(self, peer: str, now_ns: int) -> int:
        """A new connection from `peer` ("host:port"). Over a cap it is answered Error(SERVER_BUSY) and closed."""
        cid = self._next_cid
        self._next_cid += 1
        s = _Session(cid, peer, Connection(Role.SERVER, versions=self._versions), now_ns)
        st = self.settings
        host = _host(peer)
        why = None
        if len(self.sessions) >= st.max_connections:
            why = f"{len(self.sessions)} connections open (max_connections)"
        elif self._handshaking >= st.max_handshakes:
            why = f"{self._handshaking} connections in their handshake (max_handshakes)"
        elif self._handshaking_by_host.get(host, 0) >= st.max_handshakes_per_peer:
            n = self._handshaking_by_host[host]
            why = f"{n} connections from {host} in their handshake (max_handshakes_per_peer)"
        self.sessions[cid] = s
        if why is not None:
            self.refused_connections += 1
            if now_ns - self._refusal_logged_ns >= 1_000_000_000:  # at most a line a second, with the count
                self._refusal_logged_ns = now_ns
                self._log(logging.WARNING, f"{peer}: connection refused: {why} ({self.refused_connections} so far)")
            self._fail(s, RemoteProtocolError(ErrorCode.SERVER_BUSY, "server busy: too many connections"), now_ns)
            return cid
        s.handshaking = True
        self._handshaking += 1
        self._handshaking_by_host[host] = self._handshaking_by_host.get(host, 0) + 1
        heapq.heappush(self._timers, (now_ns + round(st.handshake_timeout_s * 1e9), cid, 0))
        return cid

    def _handshake_over(self, s: _Session) -> None:
        if s.handshaking:
            s.handshaking = False
            self._handshaking -= 1
            host = _host(s.peer)
            left = self._handshaking_by_host[host] - 1
            if left:
                self._handshaking_by_host[host] = left
            else:
                del self._handshaking_by_host[host]

    def receive_data(self, cid: int, data: bytes, now_ns: int) -> None:
        """Bytes from the robot (b"" for end of stream)."""
        s = self.sessions.get(cid)
        if s is None or s.closed:
            return
        conn = s.conn
        clock = self._clock
        self._rt_check = None
        try:
            conn.receive_data(data)
            while not s.closed:
                t0 = clock()
                ev = conn.next_event()
                if ev is NEED_DATA or isinstance(ev, ConnectionClosed):
                    break
                s.decode_ns = clock() - t0
                self._record(s, "rx", conn.last_frame, now_ns)
                t = type(ev)
                if t is State:
                    self.on_state(s, ev, now_ns)
                elif t is Hello:
                    self.on_hello(s, ev, now_ns)
                elif t is Auth:
                    self.on_auth(s, now_ns)
                elif t is Fault:
                    self.on_fault(s, ev, now_ns)
                elif t is Bye:
                    self.on_bye(s, now_ns)
                elif t is Error:
                    self.on_error(s, ev, now_ns)
        except RemoteProtocolError as exc:
            if conn.last_frame:
                self._record(s, "rx", conn.last_frame, now_ns)
            self.on_protocol_error(s, exc, now_ns)
        except Exception as exc:  # noqa: BLE001 - a server bug handling one robot must not kill the server
            self._log(logging.ERROR, f"robot {s.name}: internal error while handling its data: {exc!r}")
            self.on_protocol_error(
                s, RemoteProtocolError(ErrorCode.INTERNAL, f"server failed handling the message: {exc}"), now_ns
            )
        run = self._rt_check
        if run is not None:
            # Every State this read brought is in: one tick for the newest period, never a burst of
            # ticks for States that queued up while the server was away (those periods are skipped).
            self._rt_check = None
            if run.state is RunState.RUNNING and min(run.period_of) >= run.next_tick:
                self._realtime_tick(run, min(run.period_of), now_ns, fallback=False)

    def connection_lost(self, cid: int, now_ns: int, why: str | None = None) -> None:
        s = self.sessions.pop(cid, None)
        if s is None:
            return
        s.closed = True
        self._handshake_over(s)
        self.on_lost(s, now_ns, why)

    def on_timer(self, now_ns: int) -> None:
        while self._timers and self._timers[0][0] <= now_ns:
            _, cid, kind = heapq.heappop(self._timers)
            s = self.sessions.get(cid)
            if s is None or s.closed:
                continue
            if kind == 0 and s.conn.state in (SessionState.HANDSHAKE, SessionState.AUTHENTICATING):
                what = "Hello" if s.conn.state is SessionState.HANDSHAKE else "Auth"
                self._log(logging.WARNING, f"{s.peer}: no {what} within {self.settings.handshake_timeout_s:.1f} s")
                self._fail(s, RemoteProtocolError(ErrorCode.HANDSHAKE_TIMEOUT,
                                                  f"no {what} within the handshake timeout"), now_ns)
            elif kind == 2 and s.run is None and s.conn.state is SessionState.MONITORING:
                # A session may not hold its robot id forever without its run starting.
                t = self.settings.monitoring_timeout_s
                self._log(logging.WARNING, f"robot {s.name}: no run within {t:.0f} s of its Welcome, stopping it")
                if s.conn.can_send(Stop):
                    self._send(s, Stop(code=ErrorCode.MONITORING_TIMEOUT.value,
                                       reason=f"no run started within the monitoring timeout ({t:.0f} s)"), now_ns)
                self._arm_stop_timer(s, now_ns)
            elif kind == 1 and s.stop_deadline_ns is not None:
                self._log(logging.WARNING, f"robot {s.name}: no Bye within the stop timeout, closing")
                self._close(s, abort=True)
        for g in self.groups.values():
            run = g.run
            if run is None or run.state is not RunState.RUNNING:
                continue
            if run.lockstep:
                limit = round(self.settings.lockstep_timeout_s * 1e9)
                if now_ns - run.progress_ns > limit:
                    waiting = [s.robot_id for i, s in enumerate(run.sessions)
                               if s.state_count - 1 - run.base_count[i] < run.next_tick] or [run.sessions[0].robot_id]
                    idle_s = (now_ns - run.progress_ns) / 1e9
                    self._safe_stop(run, waiting[0], StopCause.STATE_STALE, f"no State for {idle_s:.2f} s", now_ns)
                continue
            for i, wd in enumerate(run.watchdogs):
                if wd.check(now_ns) is WatchdogStatus.FAULT:
                    s = run.sessions[i]
                    age_ms = (wd.age_ns(now_ns) or 0) / 1e6
                    self._safe_stop(run, s.robot_id, StopCause.STATE_STALE,
                                    f"no State for {age_ms:.1f} ms (> {self.settings.stale_periods} periods)", now_ns)
                    break
            else:
                if run.deadline_ns is not None and now_ns >= run.deadline_ns:
                    self._fallback_tick(run, now_ns)

    def next_timer_ns(self) -> int | None:
        """When `on_timer` must be called next (None: nothing pending)."""
        t = self._timers[0][0] if self._timers else None
        for g in self.groups.values():
            run = g.run
            if run is None or run.state is not RunState.RUNNING:
                continue
            if run.lockstep:
                # Rounded up to a grid of 2^26 ns (67 ms): the time then changes a few times a second,
                # not with every State, so the adapter keeps its timer instead of re-arming it per
                # State; the stop comes at most 67 ms after the timeout (on_timer checks it exactly).
                c = run.progress_ns + round(self.settings.lockstep_timeout_s * 1e9)
                c = (c | (_LOCKSTEP_TIMER_GRID_NS - 1)) + 1
            else:
                c = min(wd.fault_after_ns() for wd in run.watchdogs)
                if run.deadline_ns is not None:
                    c = min(c, run.deadline_ns)
            if c != float("inf"):
                t = int(c) if t is None else min(t, int(c))
        return t

    def trace_opened(self, run: Run, recorder, now_ns: int) -> None:
        """The recorder `OpenTrace` asked for (None if it could not be opened)."""
        if run.state is RunState.STARTING:
            run.recorder = recorder
            if recorder is not None:
                run.record_frames = getattr(recorder, "wants_frames", True)
                run.tick_due = getattr(recorder, "tick_due", None)
            self._start(run, now_ns)
        elif recorder is not None:  # stopped while the trace was opening: nothing to record
            recorder.close(None, 0)

    def shutdown(self, reason: str, now_ns: int) -> None:
        """Stop every run (Stop SERVER_SHUTDOWN) and every idle session; accept no more runs."""
        self.accepting = False
        for g in self.groups.values():
            g.closed_for_runs = True
            if g.run is not None and g.run.state in (RunState.RUNNING, RunState.STARTING):
                self._safe_stop(g.run, None, StopCause.SERVER_SHUTDOWN, reason, now_ns)
        for s in list(self.sessions.values()):
            if s.run is None:
                if s.conn.can_send(Stop):
                    self._send(s, Stop(code=ErrorCode.SERVER_SHUTDOWN.value, reason=reason[:200]), now_ns)
                self._close(s)

    def robot_not_reading(self, cid: int, now_ns: int) -> None:
        """The adapter's buffer for this robot passed its high-water mark: fail it, stop its group."""
        s = self.sessions.get(cid)
        if s is None or s.closed:
            return
        self._log(logging.ERROR, f"robot {s.name}: more than {self.settings.max_unread_bytes} bytes unread, "
                  "aborting its connection")
        run = s.run
        self._close(s, abort=True)
        if run is not None:
            self._safe_stop(run, s.robot_id, ErrorCode.ROBOT_NOT_READING, "the robot stopped reading", now_ns)

    def take_outputs(self) -> list:
        out, self._out = self._out, []
        return out

    # -- message handlers --------------------------------------------------------------------

    def on_hello(self, s: _Session, hello: Hello, now_ns: int) -> None:
        conn = s.conn
        version = negotiate(conn.versions, (hello.version_min, hello.version_max))
        if version is None:
            rej = conn.version_reject()
            self._log(logging.WARNING, f"{s.peer}: refused robot {hello.robot_id!r}: {rej.reason}")
            self._send(s, rej, now_ns)
            self._close(s)
            return
        if self.authn is not None:
            # Authentication comes before any check that would tell a stranger what is configured.
            msg = self.authn.on_hello(conn, _host(s.peer), now_ns).message(conn)
            if msg is not None:
                if type(msg) is Reject:
                    self._log(logging.WARNING, f"{s.peer}: refused robot {hello.robot_id!r}: {msg.code}")
                    self._send(s, msg, now_ns)
                    self._close(s)
                else:
                    self._send(s, msg, now_ns)  # the Challenge; Welcome waits for a verified Auth
                return
        self._admit(s, hello, version, now_ns)

    def on_auth(self, s: _Session, now_ns: int) -> None:
        conn = s.conn
        result = self.authn.verify_connection(conn, _host(s.peer), now_ns)
        if not result.ok:
            self._log(logging.WARNING, f"{s.peer}: robot {conn.hello.robot_id!r} failed authentication: "
                      f"{result.log_reason}")
            self._send(s, result.reject(conn), now_ns)
            self._close(s)
            return
        self._admit(s, conn.hello, conn.version, now_ns)

    def _admit(self, s: _Session, hello: Hello, version, now_ns: int) -> None:
        """The configuration's checks of an (authenticated, where required) Hello, then Welcome."""
        name = self._owner.get(hello.robot_id)
        if name is None:
            self._reject(s, ErrorCode.UNKNOWN_ROBOT, f"robot id {hello.robot_id!r} is not configured here", now_ns)
            return
        group = self.groups[name]
        plan = group.plan
        idx = plan.index(hello.robot_id)
        rp = plan.robots[idx]
        live = group.sessions.get(hello.robot_id)
        if live is not None and not live.closed:
            self._reject(s, ErrorCode.DUPLICATE_ROBOT, f"robot {hello.robot_id!r} already has a live session", now_ns)
            return
        if group.run is not None or group.closed_for_runs:
            self._reject(s, ErrorCode.SERVER_BUSY, f"group {name!r} is not accepting robots now (a run is active)",
                         now_ns)
            return
        if hello.arm_dof != rp.model.n_m:
            self._reject(s, ErrorCode.DOF_MISMATCH, f"robot {hello.robot_id!r} reports arm_dof={hello.arm_dof}, "
                         f"the scenario's model has n_m={rp.model.n_m}", now_ns)
            return
        if hello.model_hash != rp.model.model_hash:
            if self.settings.require_model_hash:
                self._reject(s, ErrorCode.MODEL_HASH_MISMATCH,
                             f"model hash {hello.model_hash} differs from the scenario's {rp.model.model_hash}", now_ns)
                return
            if hello.robot_id not in self._hash_warned:
                self._hash_warned.add(hello.robot_id)
                self._log(logging.WARNING, f"robot {hello.robot_id}: model hash {hello.model_hash} differs from the "
                          f"controller's {rp.model.model_hash} (parameter mismatch?)")
        if group.mode.value not in hello.capabilities:
            self._reject(s, ErrorCode.MODE_UNSUPPORTED,
                         f"group {name!r} runs {group.mode.value}, robot offers {sorted(hello.capabilities)}", now_ns)
            return
        period_ns = plan.period_ns
        st = self.settings
        welcome = Welcome(
            version=version,
            session_id=f"{name}.{group.runs_started + 1}.{hello.robot_id}"[:64],
            server_software_version=SOFTWARE,
            mode=group.mode,
            period_ns=period_ns,
            command_timeout_ns=st.command_timeout_periods * period_ns,
            fault_timeout_ns=max(round(st.fault_timeout_s * 1e9), st.command_timeout_periods * period_ns),
            tau_limit_nm=tuple(float(v) for v in rp.limits_nm),
        )
        if not self._send(s, welcome, now_ns):
            self._close(s)
            return
        self._handshake_over(s)
        heapq.heappush(self._timers, (now_ns + round(st.monitoring_timeout_s * 1e9), s.cid, 2))
        s.robot_id, s.group, s.index = hello.robot_id, group, idx
        s.meas = np.zeros(measurement_size(rp.model.n_m))
        group.sessions[hello.robot_id] = s
        self._log(logging.INFO, f"robot {hello.robot_id} connected from {s.peer} ({hello.robot_model}, "
                  f"protocol {version}, {group.mode.value})")

    def on_state(self, s: _Session, st: State, now_ns: int) -> None:
        m = s.meas
        if m is None:
            return
        measurement_from_state(st, m)
        s.state_seq = st.seq
        s.state_stamp_ns = st.stamp_ns
        s.state_count += 1
        s.state_rx_ns = now_ns
        if st.flags:
            s.flags_seen |= st.flags & _NOTEWORTHY_FLAGS
        run = s.run
        if run is None:
            if s.group is not None and s.state_count == 1:
                self._maybe_start(s.group, now_ns)
            return
        i = s.index
        new = s.flags_seen & ~run.flags_logged[i]
        if new:
            run.flags_logged[i] |= new
            text = f"flags {StateFlag(new).name}"
            self._log(logging.WARNING, f"robot {s.robot_id}: reports {StateFlag(new).name} (first time this run)")
            run.event("warning", s.robot_id, "STATE_FLAG", text, now_ns)
        if run.state is not RunState.RUNNING:
            return
        bad = _implausible(st, m, run.state_bound[i])
        if bad is not None:
            self._safe_stop(run, s.robot_id, ErrorCode.STATE_IMPLAUSIBLE, bad, now_ns)
            return
        if run.lockstep:
            run.progress_ns = now_ns
            self._lockstep_advance(run, now_ns)
            return
        run.watchdogs[i].feed(now_ns)
        lag = s.cmd_seq - 1 - st.applied_command_seq  # Commands sent after the one this State applied
        q = run.quality[i]
        q[min(lag, len(q) - 1)] += 1
        if lag > run.max_lag:
            self._safe_stop(run, s.robot_id, ErrorCode.COMMAND_LAG,
                            f"the robot applies a Command {lag} periods older than the newest "
                            f"(> {run.max_lag}): the link is too slow", now_ns)
            return
        # The robots' clocks keep the period: a State's period is its sampling instant (stamp_ns on the
        # robot's clock, mapped onto ours by the smallest transit seen) counted from the run's period 0.
        # Counting States would leave a robot that once skipped a sample slot behind the others for
        # good; anchoring each robot on its own first State would, when one robot's State of a slot
        # arrived just after Start and the other's just before.
        T = run.period_ns
        off = min(run.clock_offset[i] + (T >> 10), now_ns - st.stamp_ns)
        run.clock_offset[i] = off
        p = (st.stamp_ns + off - run.t0_ns + (T >> 1)) // T
        run.period_of[i] = p
        k = run.next_tick
        if p < k:
            return  # an old period's State (the fallback already ticked without it): kept as the freshest
        if run.first_rx_ns is None:
            run.first_rx_ns = now_ns
            run.deadline_ns = now_ns + run.margin_ns
        self._rt_check = run  # receive_data ticks once its bytes are all read

    def on_fault(self, s: _Session, msg: Fault, now_ns: int) -> None:
        s.faults += 1
        if s.faults > 1:
            return  # one Fault ends the run; repeats are counted, not logged (a peer must not flood the log)
        self._log(logging.ERROR, f"robot {s.name}: Fault {msg.code}: {msg.detail}")
        if s.run is not None:
            s.run.event("error", s.robot_id, msg.code, msg.detail, now_ns)
            self._safe_stop(s.run, s.robot_id, msg.code, f"robot fault: {msg.detail}", now_ns)
        self._arm_stop_timer(s, now_ns)

    def on_bye(self, s: _Session, now_ns: int) -> None:
        if s.conn.can_send(Bye):
            self._send(s, Bye(), now_ns)
        self._close(s)

    def on_error(self, s: _Session, msg: Error, now_ns: int) -> None:
        self._log(logging.ERROR, f"robot {s.name}: sent Error {msg.code}: {msg.message}")
        if s.run is not None:
            self._safe_stop(s.run, s.robot_id, msg.code, f"robot reported a protocol error: {msg.message}", now_ns)
        self._close(s)

    def on_protocol_error(self, s: _Session, exc: ProtocolError, now_ns: int) -> None:
        self._log(logging.ERROR, f"robot {s.name}: protocol error {exc.code}: {exc}")
        run = s.run
        self._fail(s, exc, now_ns)
        if run is not None:
            self._safe_stop(run, s.robot_id, exc.code, f"protocol error: {exc}", now_ns)

    def on_lost(self, s: _Session, now_ns: int, why: str | None) -> None:
        run = s.run
        g = s.group
        if g is not None and g.sessions.get(s.robot_id) is s:
            del g.sessions[s.robot_id]
        if run is not None:
            if run.state in (RunState.RUNNING, RunState.STARTING):
                text = f"connection lost ({why})" if why else "connection closed"
                self._log(logging.ERROR, f"robot {s.robot_id}: {text} during the run")
                self._safe_stop(run, s.robot_id, StopCause.CONNECTION_LOST, text, now_ns)
            self._check_done(run, now_ns)
        elif s.robot_id is not None:
            self._log(logging.INFO, f"robot {s.robot_id} disconnected")

    # -- runs --------------------------------------------------------------------------------

    def _maybe_start(self, group: _Group, now_ns: int) -> None:
        if group.run is not None or group.closed_for_runs or not self.accepting:
            return
        ids = [r.robot_id for r in group.plan.robots]
        for rid in ids:
            s = group.sessions.get(rid)
            if s is None or s.closed or s.conn.state is not SessionState.MONITORING or s.state_count == 0:
                return
        group.runs_started += 1
        run = Run(self, group, [group.sessions[rid] for rid in ids], group.runs_started)
        group.run = run
        if self.tracing:
            self._out.append(OpenTrace(run))
        else:
            self._start(run, now_ns)

    def _start(self, run: Run, now_ns: int) -> None:
        run.state = RunState.RUNNING
        self._log(logging.INFO, f"group {run.group_name}: run {run.run_no} starts ({run.group.mode.value}, "
                  f"{len(run.sessions)} robots, {run.n_ticks} ticks of {run.period_ns / 1e6:.1f} ms)")
        self._out.append(RunStarted(run))
        for i, s in enumerate(run.sessions):
            if run.record_frames:
                for direction, t_ns, frame in s.pre_run_frames:
                    run.recorder.frame(s.robot_id, direction, t_ns + self.wall_offset_ns, frame)
            s.pre_run_frames.clear()
            run.base_count[i] = s.state_count - 1  # the State in hand is tick 0's
            run.clock_offset[i] = s.state_rx_ns - s.state_stamp_ns
            run.period_of[i] = 0
            run.watchdogs[i].reset(s.state_rx_ns)
            self._send(s, Start(stamp_ns=self._stamp(run, 0, now_ns), state_seq=s.state_seq, first_command_seq=0),
                       now_ns)
        run.progress_ns = now_ns
        # Period 0 is the newest of the States in hand (so no robot's next State rounds to period 0).
        run.t0_ns = max(s.state_stamp_ns + off for s, off in zip(run.sessions, run.clock_offset, strict=True))
        if run.lockstep:
            self._lockstep_advance(run, now_ns)
        else:
            self._realtime_tick(run, 0, now_ns, fallback=False)  # tick 0 answers the States in hand

    @staticmethod
    def _stamp(run: Run, k: int, now_ns: int) -> int:
        # Lockstep stamps are simulated time (deterministic bytes); real time the server's monotonic clock.
        return k * run.period_ns if run.lockstep else now_ns

    def _lockstep_advance(self, run: Run, now_ns: int) -> None:
        k = run.next_tick
        for i, s in enumerate(run.sessions):
            if s.state_count - 1 - run.base_count[i] < k:
                return
        if k >= run.n_ticks:
            self._finish(run, now_ns)
            return
        run.next_tick = k + 1
        self._tick(run, k, now_ns, now_ns)

    def _realtime_tick(self, run: Run, k: int, now_ns: int, *, fallback: bool) -> None:
        k = min(k, run.n_ticks - 1)  # States past the end: the last period ticks with them, then Stop
        run.skipped_periods += k - run.next_tick
        run.next_tick = k + 1
        trigger_ns = run.first_rx_ns if run.first_rx_ns is not None else now_ns
        run.first_rx_ns = None
        run.deadline_ns = None
        self._tick(run, k, now_ns, trigger_ns)
        if k == run.n_ticks - 1 and run.state is RunState.RUNNING:
            self._finish(run, now_ns)
            return
        # States of the next period that arrived before this tick (a robot ahead of the others)
        # start its fallback clock now.
        ahead = [s.state_rx_ns for i, s in enumerate(run.sessions) if run.period_of[i] >= run.next_tick]
        if ahead:
            run.first_rx_ns = min(ahead)
            run.deadline_ns = run.first_rx_ns + run.margin_ns

    def _fallback_tick(self, run: Run, now_ns: int) -> None:
        """The period's deadline passed without every State: tick with the freshest, count the late."""
        k = run.next_tick
        for i, p in enumerate(run.period_of):
            if p < k:
                run.late_states[i] += 1
        run.fallback_ticks += 1
        self._realtime_tick(run, k, now_ns, fallback=True)

    def _tick(self, run: Run, k: int, now_ns: int, trigger_ns: int) -> None:
        """One control step: controller, then a Command to every robot (the hot path)."""
        clock = self._clock
        start = clock()
        tm = run.timing
        tm.start[k] = start  # so a benchmark can tell which ticks fell in which window of its own
        tm.lateness[k] = start - trigger_ns
        if run._last_start_ns:
            tm.interval[k] = start - run._last_start_ns
        run._last_start_ns = start
        try:
            run.controller.tick(k, run.meas)
        except GroupFault as fault:
            self._safe_stop(run, fault.robot_id, StopCause.CONTROLLER_FAULT, fault.reason, now_ns)
            return
        t1 = clock()
        ph = run.controller.phase_ns
        stamp = self._stamp(run, k, now_ns)
        step = run.lockstep
        decode = 0
        rtt = tm.round_trip[k]
        commands = run.controller.commands
        for i, s in enumerate(run.sessions):
            wheel, _, tau = commands(i)
            # Tuples of float (one tolist each) take the Command's fast check; numpy arrays would be
            # coerced element by element. arm_tau_nm is tau_red's arm part (eq. 47 splits only the base).
            red = tuple(tau.tolist())
            cmd = Command._of((s.cmd_seq, s.state_seq, stamp, step, tuple(wheel.tolist()), red[2:], red))
            if self._send(s, cmd, now_ns):
                s.cmd_seq += 1
                rtt[i] = clock() - s.state_rx_ns  # this robot's State in -> its Command out
            decode += s.decode_ns
        end = clock()
        tm.decode[k] = decode
        tm.reference[k] = ph[1]
        tm.control[k] = ph[0] + ph[2]
        tm.encode[k] = end - t1
        tm.slack[k] = trigger_ns + run.period_ns - end
        if end > trigger_ns + run.period_ns:
            tm.late_ticks += 1
        run.ticks_done += 1
        rec = run.recorder
        if rec is not None:
            t_wall_ns = now_ns + self.wall_offset_ns
            if run.tick_due is None or run.tick_due(t_wall_ns):
                rec.tick(k, t_wall_ns, tm.row(k))

    def _finish(self, run: Run, now_ns: int) -> None:
        """The scenario ran to t_f: Stop(SCENARIO_COMPLETE) to every robot."""
        if run.state is not RunState.RUNNING:
            return
        run.state = RunState.STOPPING
        run.stop_reason = {"code": StopCause.SCENARIO_COMPLETE.value, "robot": None, "reason": "scenario complete"}
        self._stop_all(run, StopCause.SCENARIO_COMPLETE.value, "scenario complete", None, now_ns)
        self._check_done(run, now_ns)

    def _safe_stop(self, run: Run, robot_id: str | None, code: str, reason: str, now_ns: int) -> None:
        """Stop the whole group: Stop(code) to the robot at fault, Stop(GROUP_STOP) to the others."""
        if run.state not in (RunState.RUNNING, RunState.STARTING):
            return
        run.state = RunState.STOPPING
        code = str(code)
        run.stop_reason = {"code": code, "robot": robot_id, "reason": reason}
        at = run.next_tick if run.lockstep else run.ticks_done
        self._log(logging.ERROR, f"group {run.group_name}: safe stop at tick {at}: robot {robot_id}: {reason} ({code})")
        run.event("error", robot_id, code, reason, now_ns)
        self._stop_all(run, code, reason, robot_id, now_ns)
        self._check_done(run, now_ns)

    def _stop_all(self, run: Run, code: str, reason: str, culprit: str | None, now_ns: int) -> None:
        for s in run.sessions:
            if s.closed:
                continue
            if culprit is None or s.robot_id == culprit:
                msg = Stop(code=code, reason=reason[:200])
            else:
                msg = Stop(code=ErrorCode.GROUP_STOP.value, reason=f"robot {culprit}: {reason}"[:200])
            if s.conn.can_send(Stop):
                self._send(s, msg, now_ns)
            self._arm_stop_timer(s, now_ns)

    def _check_done(self, run: Run, now_ns: int) -> None:
        if run.state is not RunState.STOPPING:
            return
        if any(not s.closed and s.conn.state not in (SessionState.CLOSED, SessionState.ERROR) for s in run.sessions):
            return
        run.state = RunState.DONE
        for s in run.sessions:
            # Each session names its run, the run lists its sessions: a cycle that only the collector,
            # which real-time runs keep off, could free. Its sessions are closed: none reads it again.
            s.run = None
        group = run.group
        if group.run is run:
            group.run = None
        if not group.cfg.repeat:
            group.closed_for_runs = True
        self._out.append(RunEnded(run))

    def result(self, run: Run) -> RunResult:
        """The ended run's result (computed once: the log-only maths and the summary take a while, so
        the adapter asks for it after the goodbyes are on the wire)."""
        if run.result is None:
            run.result = self._result(run)
            ok = run.result.passed
            code = run.stop_reason["code"] if run.stop_reason else "?"
            self._log(logging.INFO if ok else logging.WARNING,
                      f"group {run.group_name}: run {run.run_no} ended: {code}, {'passed' if ok else 'FAILED'}")
        return run.result

    def _result(self, run: Run) -> RunResult:
        tm = run.timing
        sc = run.plan.scenario
        timing = {
            "mode": run.group.mode.value,
            "ticks": run.ticks_done,
            "late_ticks": tm.late_ticks,
            "fallback_ticks": run.fallback_ticks,
            "late_states": dict(zip((s.robot_id for s in run.sessions), run.late_states, strict=True)),
            "skipped_ticks": run.skipped_periods,
            "connection_quality": {s.robot_id: _quality(q) for s, q in zip(run.sessions, run.quality, strict=True)},
            "tick_lateness": distribution(tm.lateness),
            "tick_interval": distribution(tm.interval),
            "slack": distribution(tm.slack),
            "round_trip_state_to_command": distribution(tm.round_trip),
            "phases": {
                name: distribution(getattr(tm, name)) for name in ("decode", "reference", "control", "encode")
            },
        }
        fill_derived(run.plan, run.controller.log)
        summary = summarize(
            run.controller.log, sc, run.n_ticks,
            group=run.group_name, run=run.run_no, stop=run.stop_reason, deadlines=timing,
            robots_sessions={s.robot_id: {"commands": s.cmd_seq, "states": s.state_count} for s in run.sessions},
        )
        completed = run.stop_reason is not None and run.stop_reason["code"] == StopCause.SCENARIO_COMPLETE.value
        summary["completed"] = completed
        summary["passed"] = bool(summary["passed"] and completed)
        return RunResult(run.group_name, run.run_no, summary, run.controller.log, tm)

    # -- sessions ----------------------------------------------------------------------------

    def _send(self, s: _Session, msg, now_ns: int) -> bool:
        """Encode one message for the session; False if it cannot take it (closed or illegal now)."""
        if s.closed:
            return False
        try:
            data = s.conn.send(msg)
        except LocalProtocolError as exc:
            self._log(logging.ERROR, f"robot {s.name}: cannot send {type(msg).__name__}: {exc}")
            return False
        self._out.append(Send(s.cid, data))
        self._record(s, "tx", data, now_ns)
        return True

    def _reject(self, s: _Session, code: str, reason: str, now_ns: int) -> None:
        rid = s.conn.hello.robot_id if s.conn.hello else "?"
        self._log(logging.WARNING, f"{s.peer}: refused robot {rid!r}: {reason}")
        v = s.conn.versions
        self._send(s, Reject(code=code, reason=reason[:500], version_min=v[0], version_max=v[1]), now_ns)
        self._close(s)

    def _fail(self, s: _Session, exc: ProtocolError, now_ns: int) -> None:
        """Tell the peer what went wrong (one Error frame), then close."""
        if s.closed:
            return
        try:
            data = s.conn.send_error_for(exc)
            self._out.append(Send(s.cid, data))
            self._record(s, "tx", data, now_ns)
        except ProtocolError:
            pass
        self._close(s)

    def _close(self, s: _Session, *, abort: bool = False) -> None:
        if not s.closed:
            s.closed = True
            self._handshake_over(s)
            self._out.append(Close(s.cid, abort))
            if s.run is not None:
                self._check_done(s.run, s.state_rx_ns)

    def _arm_stop_timer(self, s: _Session, now_ns: int) -> None:
        if s.stop_deadline_ns is None and not s.closed:
            s.stop_deadline_ns = now_ns + round(self.settings.stop_timeout_s * 1e9)
            heapq.heappush(self._timers, (s.stop_deadline_ns, s.cid, 1))

    def _record(self, s: _Session, direction: str, frame: bytes, now_ns: int) -> None:
        run = s.run
        if run is not None and run.recorder is not None:
            if run.record_frames:
                run.recorder.frame(s.robot_id or s.peer, direction, now_ns + self.wall_offset_ns, frame)
        elif len(s.pre_run_frames) < _PRE_RUN_FRAMES:
            s.pre_run_frames.append((direction, now_ns, frame))

    def _log(self, level: int, message: str) -> None:
        # Peers' text (robot_model, Fault.detail, Error.message, ...) is in these lines: escape every
        # control, bidi and line-separator character so no peer can forge or hide a log line.
        self._out.append(Log(level, escape_log_field(message, max_chars=2000)))


_REFUSED_FLAGS = int(StateFlag.ESTOP | StateFlag.FAULT_PENDING)


def _implausible(st: State, m: np.ndarray, bound: list[float]) -> str | None:
    """Why this State must not be commanded (None if it may): an ESTOP / FAULT_PENDING flag, or a
    value no youBot can report (past the plan's physical bounds, `bound` as a list of float)."""
    refused = st.flags & _REFUSED_FLAGS  # plain ints: StateFlag arithmetic costs ~1 us per operation
    if refused:
        return f"the robot reports {StateFlag(refused).name}"
    # A loop over 15 Python floats is half the cost of np.abs(m) > bound and .any() (~1.2 vs 2.3 us).
    for j, (x, b) in enumerate(zip(m.tolist(), bound, strict=True)):
        if x > b or -x > b:
            return f"measurement[{j}] = {x:.6g} is beyond the physical bound {b:.6g}"
    return None


def _quality(counts: list[int]) -> dict[str, int]:
    """States per connection-quality level (lag in periods between the Command sent and the one applied)."""
    n = len(counts) - 2  # the allowed maximum lag
    levels = {"excellent": (0, 1), "good": (2, 2), "fair": (3, max(3, n // 2)), "poor": (max(3, n // 2) + 1, n)}
    out = {name: sum(counts[a : b + 1]) for name, (a, b) in levels.items()}
    out["lost"] = counts[n + 1]
    return out


def _host(peer: str) -> str:
    """The peer's address without its port (the rate limit's key: reconnects share a bucket)."""
    return peer.rsplit(":", 1)[0] if ":" in peer else peer
