"""Trace recording in a separate process, so that encoding a trace never competes with the control loop.

A trace writer thread in the server's own process shares its interpreter lock: its JSON encoding
(~0.5 ms per tick for the box pair) delayed ticks and moved the loop's round-trip p99 by ~35 %. Here the
server's run log lives in shared memory (a `SharedArena`), the loop sends only small records down a
pipe (raw frames as they crossed the wire, "row k is complete", events), and a worker process
(`python -m mmr_server.trace_worker`) runs the usual `RunRecorder` + `mmr_trace.TraceWriter` on them.

Parent side: `TraceWorker`, with the recorder interface the server calls (`frame`, `tick`, `event`,
`close`) plus `async wait()` for the worker's final counts. Every loop-side call is one os.write into
the pipe; in real time a full pipe never blocks the loop (a bounded backlog, then drops, counted).

If the server dies, the worker sees the end of its input and closes the file properly.

A live view without a trace file (issue 15) needs neither the wire frames nor every tick: the
handle then sends no frames and one tick record per 1/`live_rate_hz` of the loop's time stamps
(`mmr_trace.live.RateGate`, the live view's own rule), and the worker writes only those ticks'
rows. Handing over every tick cost the loop five pipe writes per tick and the worker a full row
(forward kinematics, JSON) per tick on a 2-core machine, for a viewer that draws 60 of the 357.
"""

from __future__ import annotations

import asyncio
import fcntl
import json
import os
import pickle
import struct
import subprocess
import sys
from collections import deque
from multiprocessing import resource_tracker, shared_memory
from typing import Any

import numpy as np

__all__ = ["SharedArena", "TraceWorker", "main"]

_HDR = struct.Struct(">cI")  # kind, payload length
_FRAME = struct.Struct(">BqH")  # direction (0 rx, 1 tx), capture_ns, robot id length
_TICK = struct.Struct(">qq")  # k, t_ns (timing floats follow)
_ALIGN = 64
_F_SETPIPE_SZ = 1031  # fcntl.F_SETPIPE_SZ (Linux), not exported by Python 3.11's fcntl


def _close_fd(shm: shared_memory.SharedMemory) -> None:
    fd = getattr(shm, "_fd", -1)
    if fd >= 0:
        os.close(fd)
        shm._fd = -1  # type: ignore[attr-defined]


class SharedArena:
    """Carves arrays out of one shared-memory block, in call order (an allocator for `RunLog`).

    `SharedArena.measure(build)` runs `build(alloc)` once with a zero-memory allocator to learn the size;
    the creating process then builds with `SharedArena.create(size)`, the attaching one with
    `SharedArena.attach(name, size)`; the same build order gives the same arrays in both.
    """

    def __init__(self, shm: shared_memory.SharedMemory | None, size: int, *, fill: bool = True):
        self.shm = shm
        self.size = size
        self._fill = fill  # the creator initialises; an attaching process must not overwrite rows
        self._offset = 0

    @staticmethod
    def measure(build) -> int:
        total = [0]

        def counting(shape, fill, dtype):
            n = int(np.prod(shape)) * np.dtype(dtype).itemsize
            total[0] += -(-n // _ALIGN) * _ALIGN
            return np.broadcast_to(np.array(fill, dtype=dtype), shape)

        build(counting)
        return max(total[0], _ALIGN)

    @classmethod
    def create(cls, size: int) -> SharedArena:
        shm = shared_memory.SharedMemory(create=True, size=size)
        # The mapping holds its own descriptor; the block's is needed no more (a server runs many runs).
        _close_fd(shm)
        return cls(shm, size)

    @classmethod
    def attach(cls, name: str, size: int) -> SharedArena:
        shm = shared_memory.SharedMemory(name=name)
        _close_fd(shm)
        # Python 3.11 registers attached blocks with the resource tracker too, which would unlink the
        # creator's block when this process exits; the creator owns it.
        try:
            resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - best effort; at worst a warning at exit
            pass
        return cls(shm, size, fill=False)

    @property
    def name(self) -> str:
        assert self.shm is not None
        return self.shm.name

    def __call__(self, shape, fill, dtype) -> np.ndarray:
        dt = np.dtype(dtype)
        n = int(np.prod(shape)) * dt.itemsize
        if self._offset + n > self.size:
            raise MemoryError(f"shared arena of {self.size} bytes is full")
        a = np.ndarray(shape, dtype=dt, buffer=self.shm.buf, offset=self._offset)
        if self._fill:
            a.fill(fill)
        self._offset += -(-n // _ALIGN) * _ALIGN
        return a

    def release(self) -> None:
        """Unmap the block once no array refers to it any more (a no-op, and retried never, if one does)."""
        if self.shm is None:
            return
        try:
            self.shm.close()
        except BufferError:  # an array still lives on it: the mapping goes when the process does
            return
        self.shm = None

    def unlink(self) -> None:
        """Remove the block's name. The memory stays mapped for as long as arrays refer to it (the run
        log outlives the run); closing the mapping under live arrays would crash the process."""
        if self.shm is None:
            return
        try:
            self.shm.unlink()
        except FileNotFoundError:
            pass


# --------------------------------------------------------------------------------- parent side


class TraceWorker:
    """The server-side handle of one run's trace worker process (the recorder the loop calls).

    Records go straight into the pipe with os.write. In real time the pipe is non-blocking: what does
    not fit waits in a small bounded backlog, flushed first at the next call; beyond the backlog a
    record is dropped and counted (the loop never waits). In lockstep the pipe blocks: the loop has
    no deadline, so it waits for the worker rather than lose anything.
    """

    _PIPE_BYTES = 1 << 20  # ask the kernel for a 1 MiB pipe (Linux; the default is 64 KiB)
    _BACKLOG_BYTES = 4 << 20

    def __init__(self, proc: subprocess.Popen, arena: SharedArena, *, realtime: bool, tick_gate=None):
        """`tick_gate`: a `RateGate` thinning the tick records, and no frames sent (a live view only)."""
        self._proc = proc
        self._arena = arena
        self._fd = proc.stdin.fileno()
        self._realtime = realtime
        self._backlog: deque[bytes] = deque()
        self._backlog_bytes = 0
        self.dropped = {"frame": 0, "tick": 0, "event": 0}
        self.sent = {"frame": 0, "tick": 0, "event": 0}
        self._gate = tick_gate
        # The core asks these before it builds a record (ServerCore.trace_opened): with a live view
        # alone it hands over no frames and only the ticks the gate lets through.
        self.wants_frames = tick_gate is None
        self.tick_due = self._tick_due if tick_gate is not None else None
        self.not_sent = {"tick": 0}  # by design (a live view only), not lost
        self._closed = False
        self._broken = False
        try:
            fcntl.fcntl(self._fd, _F_SETPIPE_SZ, self._PIPE_BYTES)
        except (OSError, AttributeError):
            pass
        os.set_blocking(self._fd, not realtime)

    @classmethod
    async def start(
        cls,
        path: str | None,
        metadata: dict[str, Any],
        plan,
        arena: SharedArena,
        *,
        realtime: bool,
        python: str | None = None,
        live: tuple[str, int] | None = None,
        live_rate_hz: float | None = None,
    ) -> TraceWorker:
        gate = None
        if live is not None:
            from mmr_trace.live import DEFAULT_RATE_HZ, RateGate

            live_rate_hz = DEFAULT_RATE_HZ if live_rate_hz is None else live_rate_hz
            if not path and live_rate_hz > 0:
                gate = RateGate(live_rate_hz)
        proc = subprocess.Popen(
            [python or sys.executable, "-m", "mmr_server.trace_worker", *(["--live-only"] if gate is not None else [])],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        )
        self = cls(proc, arena, realtime=realtime, tick_gate=gate)
        blob = pickle.dumps(
            {"path": str(path) if path else None, "metadata": metadata, "plan": plan, "arena": arena.name,
             "size": arena.size, "live": live, "live_rate_hz": live_rate_hz, "every_tick": gate is None},
            protocol=pickle.HIGHEST_PROTOCOL,
        )
        self._send(b"S", blob, "event", must=True)
        return self

    def _write_all(self, data: bytes) -> bool:
        """Write data; in non-blocking mode stop at a full pipe and keep the rest. False if it broke."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                self._backlog.appendleft(bytes(view))
                self._backlog_bytes += len(view)
                return True
            except (BrokenPipeError, OSError):
                self._broken = True
                return False
            view = view[n:]
        return True

    def _flush_backlog(self) -> bool:
        """Write what waits; True when the backlog is empty."""
        while self._backlog:
            data = self._backlog.popleft()
            self._backlog_bytes -= len(data)
            if not self._write_all(data) or self._backlog:
                return not self._backlog and not self._broken
        return True

    def _send(self, kind: bytes, payload: bytes, counter: str, *, must: bool = False) -> None:
        if self._broken or (self._closed and not must):
            self.dropped[counter] += 1
            return
        record = _HDR.pack(kind, len(payload)) + payload
        if self._backlog and not self._flush_backlog():
            if must or self._backlog_bytes + len(record) <= self._BACKLOG_BYTES:
                self._backlog.append(record)
                self._backlog_bytes += len(record)
                self.sent[counter] += 1
            else:
                self.dropped[counter] += 1
            return
        if self._write_all(record):
            self.sent[counter] += 1

    # the recorder interface (loop thread, non-blocking in real time)

    def frame(self, robot_id: str, direction: str, capture_ns: int, data: bytes) -> None:
        rid = robot_id.encode()
        self._send(b"F", _FRAME.pack(direction == "tx", capture_ns, len(rid)) + rid + data, "frame")

    def _tick_due(self, t_ns: int) -> bool:
        if self._gate.due(t_ns):
            return True
        self.not_sent["tick"] += 1
        return False

    def tick(self, k: int, t_ns: int, timing: tuple[float, ...]) -> None:
        """Send a tick record (the caller asked `tick_due` first, when it is not None)."""
        self._send(b"T", _TICK.pack(k, t_ns) + struct.pack(f">{len(timing)}d", *timing), "tick")

    def event(self, log_time_ns: int, level, robot_id: str | None, code: str, text: str) -> None:
        rec = json.dumps([log_time_ns, level, robot_id, code, text]).encode()
        self._send(b"E", rec, "event")

    def close(self, summary: dict | None, ticks_done: int) -> None:
        """Hand over the summary; `wait()` finishes the hand-over and returns when the file is complete."""
        if self._closed:
            return
        from .summary import json_ready  # not at the top: the worker process imports this module too

        self._send(b"C", json.dumps({"summary": json_ready(summary), "ticks_done": ticks_done}).encode(), "event",
                   must=True)
        self._closed = True

    async def wait(self, timeout_s: float = 300.0) -> dict[str, Any]:
        """The worker's counts once it has written and closed the file."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while self._backlog and not self._broken and loop.time() < deadline:
            if not self._flush_backlog():
                await asyncio.sleep(0.01)
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        def collect() -> bytes:
            out = self._proc.stdout.read()
            self._proc.wait()
            return out

        try:
            out = await asyncio.wait_for(loop.run_in_executor(None, collect), timeout_s)
        except TimeoutError:
            self._proc.kill()
            self._arena.unlink()
            return {"error": f"the trace worker did not finish within {timeout_s} s"}
        self._arena.unlink()
        try:
            stats = json.loads(out.decode().strip().splitlines()[-1])
        except (ValueError, IndexError):
            stats = {"error": f"the trace worker exited with status {self._proc.returncode}"}
        stats["dropped_before_worker"] = dict(self.dropped)
        stats["sent_to_worker"] = dict(self.sent)
        if self._gate is not None:
            stats["not_sent_live_only"] = dict(self.not_sent)
        stats["dropped_total"] = stats.get("dropped_total", 0) + sum(self.dropped.values())
        return stats


# --------------------------------------------------------------------------------- worker side


def _read_exact(f, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def _threads() -> list[int]:
    """This process's thread ids: Linux keeps nice and the scheduling policy per thread, and
    numpy's BLAS pool starts its threads at import, before the worker lowers its priority."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _each_thread(apply) -> None:
    """apply(tid) on every thread of this process; a thread it cannot change is left as it is."""
    for tid in _threads():
        try:
            apply(tid)
        except (AttributeError, OSError):
            pass


def _lower_priority() -> None:
    """The trace is less urgent than the control loop and the robots, but must keep up on average."""
    _each_thread(lambda tid: os.setpriority(os.PRIO_PROCESS, tid, 10))


def _idle_priority() -> None:
    """A live view alone (no trace file to keep whole): nice 19, the lowest normal priority (a
    weight of 15 against the loop's 1024). SCHED_IDLE was tried twice: on a loaded machine its live
    runs safe-stopped (COMMAND_LAG, as did one without a live view), and on a quiet one its median
    round-trip p99 over 5 rounds was 674 us against nice 19's 626 (bench_live_loop.py --baseline-tree).
    Its cost when the machine is saturated: the view lags."""
    _each_thread(lambda tid: os.setpriority(os.PRIO_PROCESS, tid, 19))


def _spread_cpus() -> None:
    """Every CPU again: a lockstep run starts the worker from a server on one CPU (runner.shared_cpu),
    whose turn-taking with the robots the worker must not join. CPUs a cpuset forbids are ignored."""
    cpus = range(os.cpu_count() or 1)
    _each_thread(lambda tid: os.sched_setaffinity(tid, cpus))


def main() -> int:
    """Worker: read the start record and then frames/ticks/events from stdin until close or EOF."""
    _spread_cpus()
    # Below the loop before anything heavy: the imports and set-up that follow take ~1 s of CPU at the
    # run's first ticks, which at the parent's priority competed with the loop (issue 15).
    if "--live-only" in sys.argv[1:]:
        _idle_priority()
    else:
        _lower_priority()
    from mmr_trace import TraceWriter

    from .group import RunLog
    from .tracing import RunRecorder

    inp = sys.stdin.buffer
    hdr = _read_exact(inp, _HDR.size)
    if hdr is None:
        return 1
    kind, n = _HDR.unpack(hdr)
    if kind != b"S":
        print(json.dumps({"error": "the first record was not a start record"}), flush=True)
        return 1
    body = _read_exact(inp, n)
    if body is None:  # the server went away before it finished the start record
        return 1
    start = pickle.loads(body)
    plan = start["plan"]
    try:
        arena = SharedArena.attach(start["arena"], start["size"])
    except FileNotFoundError:  # the run ended before this worker attached: nothing to record
        print(json.dumps({"error": "the run ended before the trace worker attached"}), flush=True)
        return 1
    log = RunLog.for_plan(plan, arena)
    writer = TraceWriter(start["path"], metadata=start["metadata"], on_full="block") if start["path"] else None
    live = None
    if start.get("live"):
        # The live view publishes from this process, never from the server's loop (issue 15).
        from mmr_trace.live import LiveTee, LiveUnavailable, LiveView

        try:
            rate = start.get("live_rate_hz")
            live = LiveView.for_plan(plan, *start["live"], **({} if rate is None else {"max_rate_hz": rate}))
            writer = LiveTee(writer, live)
        except LiveUnavailable as err:
            print(f"mmr trace worker: no live view: {err}", file=sys.stderr, flush=True)
    if writer is None:
        print(json.dumps({"error": "neither a trace file nor a live view"}), flush=True)
        return 1
    every_tick = start.get("every_tick", True)
    rec = RunRecorder(writer, plan, log, backfill=every_tick)
    # A thinned live view builds a tick's rows only while a client subscribes to a per-tick channel.
    wants_ticks = (lambda: True) if every_tick or live is None else writer.wants_ticks
    summary = None
    while True:
        hdr = _read_exact(inp, _HDR.size)
        if hdr is None:
            break  # the server went away: close what we have
        kind, n = _HDR.unpack(hdr)
        body = _read_exact(inp, n)
        if body is None:
            break
        if kind == b"F":
            d, t_ns, ln = _FRAME.unpack_from(body)
            off = _FRAME.size
            rid = body[off : off + ln].decode()
            writer.frame(rid, "tx" if d else "rx", t_ns, body[off + ln :])
        elif kind == b"T":
            k, t_ns = _TICK.unpack_from(body)
            timing = struct.unpack_from(f">{(n - _TICK.size) // 8}d", body, _TICK.size)
            log.ticks_done = max(log.ticks_done, k + 1)
            if wants_ticks():
                rec.tick(k, t_ns, timing)
        elif kind == b"E":
            t, level, rid, code, text = json.loads(body)
            writer.event(t, level, rid, code, text)
        elif kind == b"C":
            c = json.loads(body)
            summary = c["summary"]
            log.ticks_done = max(log.ticks_done, int(c["ticks_done"]))
            break
    stats = rec.close(summary)
    if live is not None:
        live.close()
    print(json.dumps(stats, default=str), flush=True)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
