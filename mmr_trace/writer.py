"""`TraceWriter`: records frames, JSON channels and events into an MCAP file from a thread of its own.

The control loop calls `frame`, `json`, `event` and `defer`; each builds one tuple and puts it on a
bounded `queue.Queue` without blocking. When the queue is full the record is dropped and counted:
a real-time loop must never wait for the disk (a lockstep run, which has no deadline, may choose
`on_full="block"` and lose nothing). One writer thread does everything else: peeking at frames,
JSON encoding, MCAP record building, zstd compression, file writes.

Why the writer thread paces itself: Python threads share one interpreter lock, and a thread that
wants it back while another runs Python code can wait up to `sys.getswitchinterval()` (5 ms, more
than a 2.8 ms period). So the writer does not wake per record: it waits for a `kick()` (RunRecorder
kicks after each tick, when the loop has sent its commands and is about to wait for the next
states), then writes for at most `window_fraction` of the loop's period and leaves the rest for the
next kick, so it is done before the loop's next deadline (a backlog beyond a quarter of the queue
ignores the window). Without kicks it wakes every `wake_interval_s`. Either way it works in slices
of `slice_s` and sleeps `slice_pause_s` between them, so a loop that wakes up meanwhile gets the
lock back within a slice. Compression and file writes release the lock.

Why a SIGKILL loses little: chunks are closed and handed to the OS every `flush_interval_s`, so a
killed process leaves complete chunks up to the last flush (plus at most one partial chunk, which
readers skip). No fsync: the page cache survives a killed process; it does not survive a power cut.
"""

from __future__ import annotations

import json
import os
import platform
import queue
import socket
import sys
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from importlib import metadata as _importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

import protocol

from . import schemas as S
from .wire import mcap_sequence, peek, split_frame

__all__ = ["TraceWriter", "round_significant", "software_version", "stamp"]

_FRAME, _JSON, _EVENT, _CALL, _META = range(5)
_STOP = object()


def software_version(dist: str = "mmr") -> str:
    try:
        return _importlib_metadata.version(dist)
    except _importlib_metadata.PackageNotFoundError:
        return "unknown"


def _pick_compression(name: str) -> tuple[CompressionType, str]:
    name = name.lower()
    if name in ("auto", "zstd"):
        try:
            import zstandard  # noqa: F401

            return CompressionType.ZSTD, "zstd"
        except ImportError:
            if name == "zstd":
                raise ValueError("compression 'zstd' needs the zstandard package") from None
    if name in ("auto", "lz4"):
        try:
            import lz4.frame  # noqa: F401

            return CompressionType.LZ4, "lz4"
        except ImportError:
            if name == "lz4":
                raise ValueError("compression 'lz4' needs the lz4 package") from None
    if name in ("auto", "none", ""):
        return CompressionType.NONE, "none"
    raise ValueError(f"unknown compression {name!r} (auto, zstd, lz4, none)")


def _meta_value(v: Any) -> str:
    # MCAP metadata maps str -> str; structured values travel as JSON text.
    if isinstance(v, str):
        return v
    return json.dumps(_finite_only(v), separators=(",", ":"), sort_keys=True, default=_json_default)


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # numpy arrays and scalars
        return o.tolist()
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def encode_json(obj: Any) -> bytes:
    """One message as compact JSON, for the trace and the live view alike: NaN and +-inf as null (JSON
    has no such numbers; Foxglove shows null as a gap), numpy values through `_json_default`, keys
    that are not strings as strings. orjson rather than the json module: a control row takes 2.4 us
    against 37 (the trace worker encodes five messages a tick; its shortest round-trip floats parse
    to the same values, written e.g. 0.00001 for json's 1e-05)."""
    return orjson.dumps(obj, default=_json_default, option=orjson.OPT_NON_STR_KEYS)


def _finite_only(o: Any) -> Any:
    """o with NaN and +-inf replaced by None (JSON has no such numbers; Foxglove shows null as a gap)."""
    if isinstance(o, float):
        return o if o - o == 0.0 else None
    if isinstance(o, dict):
        return {k: _finite_only(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite_only(v) for v in o]
    if hasattr(o, "tolist"):
        return _finite_only(o.tolist())
    return o


def round_significant(a: np.ndarray, digits: int = 10) -> np.ndarray:
    """a rounded to `digits` significant decimal digits (NaN/inf/0 kept), so each prints short.

    Dividing an integer-valued float by an exact power of ten (10^0..10^22) gives the double nearest
    to the decimal, whose repr is that short decimal. Below 1e-13 the scale is inexact and the repr
    may come out longer, never less precise; below 1e-291 precision is capped by 10^300.
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        k = (digits - 1) - np.floor(np.log10(np.abs(a)))
        k[~np.isfinite(k)] = 0.0
        np.clip(k, -22.0, 300.0, out=k)
        p = 10.0 ** np.abs(k)
        return np.where(k >= 0, np.round(a * p) / p, np.round(a / p) * p)


def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove's time: {sec, nsec}."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


class TraceWriter:
    """An MCAP trace being written; see the module docstring for the threading model.

    Callable from the event loop's thread (never blocking, unless on_full="block"): `frame`, `json`,
    `event`, `defer`, `kick`; also `add_metadata` and `declare_json` (setup, may wait). Callable
    only from inside a deferred function (they run on the writer thread): `emit_json`,
    `emit_event`, `emit_metadata`, `yield_point`. `close()` blocks until everything queued is written.

    The file is created and its header and `mmr.session` metadata are written in the constructor, on
    the caller's thread: a bad path fails there, where `--trace PATH` can report it, and the session
    record is on disk before the first frame. Everything after that happens on the writer thread.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: dict[str, Any] | None = None,
        queue_size: int = 8192,
        compression: str = "auto",
        chunk_size: int = 1 << 20,
        flush_interval_s: float = 0.5,
        on_full: str = "drop",
        slice_s: float = 0.0003,
        slice_pause_s: float = 0.0001,
        wake_interval_s: float = 0.02,
        window_fraction: float = 0.5,
    ):
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if on_full not in ("drop", "block"):
            raise ValueError(f"on_full must be 'drop' or 'block', got {on_full!r}")
        self._blocking = on_full == "block"
        self.path = Path(path)
        self._ctype, self.compression = _pick_compression(compression)
        self._flush_interval = flush_interval_s
        self._slice = slice_s
        self._slice_pause = slice_pause_s
        self._wake_interval = wake_interval_s
        self._kick = threading.Event()
        self._kick_time = 0.0
        self._window_fraction = window_fraction
        self._window_end: float | None = None
        self._catch_up = max(64, queue_size // 4)
        self._slice_end = 0.0
        self._flushed_at = 0.0
        # A large buffer: the mcap Writer issues many small writes between chunk flushes.
        self._file = open(self.path, "wb", buffering=1 << 16)  # noqa: SIM115 - closed by the writer thread
        try:
            self._mcap = Writer(self._file, chunk_size=chunk_size, compression=self._ctype)
            self._mcap.start(profile="", library=f"mmr-trace {software_version()}; {_mcap_library()}")
            self.session = self._session_metadata(metadata or {})
            self._mcap.add_metadata(S.META_SESSION, self.session)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._q: queue.Queue = queue.Queue(queue_size)
        # "drop" (the default, for real time): never wait. "block": a full queue makes the caller
        # wait for the writer, for lockstep runs, which have no deadline and want every record.
        self._put = self._q.put if self._blocking else self._q.put_nowait
        self._closed = False
        self._result: dict[str, Any] | None = None
        # Caller-thread counters: only ever incremented by the callers, read by the writer thread.
        self._dropped: dict[str, int] = {}
        # Writer-thread state.
        self._written: dict[str, int] = {}
        self._errors: list[str] = []
        self._error_count = 0
        self._broken = False
        self._channels: dict[Any, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._declared: dict[str, tuple[dict[str, Any], dict[str, str]]] = {}
        self._declared_lock = threading.Lock()
        self._dirty = False
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="mmr-trace-writer", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ caller side (non-blocking)

    def frame(self, robot_id: str, direction: str, capture_ns: int, data: bytes) -> None:
        """A frame as it crossed the wire (length prefix + body), captured at `capture_ns`.

        `direction` is relative to the recording process: "rx" received, "tx" sent. `data` must not
        change afterwards (pass bytes; other buffers are copied).
        """
        if direction != "rx" and direction != "tx":
            raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
        if type(data) is not bytes:
            data = bytes(data)
        if self._closed:
            self._drop("frame")
            return
        try:
            self._put((_FRAME, robot_id, direction, capture_ns, data))
        except queue.Full:
            self._drop("frame")

    def json(self, channel: str, log_time_ns: int, obj: Any) -> None:
        """A JSON message on `channel` (declare its schema first with `declare_json`, or get a permissive one).

        `obj` is encoded later, on the writer thread: do not mutate it after the call.
        """
        if self._closed:
            self._drop("json")
            return
        try:
            self._put((_JSON, channel, log_time_ns, obj))
        except queue.Full:
            self._drop("json")

    def event(self, log_time_ns: int, level: int | str, robot_id: str | None, code: str, text: str) -> None:
        """A log/fault event on `/log` (foxglove.Log); level is 1..5 or debug/info/warning/error/fatal."""
        if self._closed:
            self._drop("event")
            return
        try:
            self._put((_EVENT, log_time_ns, level, robot_id, code, text))
        except queue.Full:
            self._drop("event")

    def defer(self, kind: str, fn: Callable[..., None], args: tuple = ()) -> bool:
        """Run `fn(*args)` on the writer thread (where it may call `emit_json`/`emit_event`).

        Returns False if the queue was full and the call was dropped (counted under `kind`).
        """
        if self._closed:
            self._drop(kind)
            return False
        try:
            self._put((_CALL, kind, fn, args))
            return True
        except queue.Full:
            self._drop(kind)
            return False

    def kick(self) -> None:
        """Tell the writer thread that now is a good time to write (the loop is about to sit idle).

        RunRecorder.tick calls it after each tick; the writer then writes for at most
        `window_fraction` of the time between kicks. Without kicks the thread still wakes every
        `wake_interval_s`. Cheap when the thread is already awake.
        """
        self._kick_time = time.perf_counter()
        if not self._kick.is_set():
            self._kick.set()

    def defer_blocking(self, kind: str, fn: Callable[..., None], args: tuple = ()) -> None:
        """Like `defer`, but waits for room: for the few calls that must not be lost (end of run)."""
        if self._closed:
            raise RuntimeError("trace writer is closed")
        self._q.put((_CALL, kind, fn, args))

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """A metadata record (values that are not str are stored as JSON text). Waits for room."""
        if self._closed:
            raise RuntimeError("trace writer is closed")
        self._q.put((_META, name, {k: _meta_value(v) for k, v in data.items()}))

    def declare_json(self, topic: str, schema: dict[str, Any], *, metadata: dict[str, str] | None = None) -> None:
        """Give `topic` its JSON schema (and channel metadata) before its first message. Any thread."""
        with self._declared_lock:
            self._declared[topic] = (schema, dict(metadata or {}))

    @property
    def dropped(self) -> int:
        """Records dropped so far because the queue was full (or the writer closed)."""
        return sum(self._dropped.values())

    @property
    def queue_depth(self) -> int:
        return self._q.qsize()

    def _drop(self, kind: str) -> None:
        d = self._dropped
        d[kind] = d.get(kind, 0) + 1

    def close(self) -> dict[str, Any]:
        """Write everything queued, the end-of-trace metadata and the MCAP summary; return the counts."""
        if self._result is not None:
            return self._result
        if not self._closed:
            self._closed = True
            self._q.put(_STOP)
            self._kick.set()
        self._thread.join()
        assert self._result is not None
        return self._result

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writer thread

    def emit_json(
        self, topic: str, log_time_ns: int, obj: Any, *, sequence: int | None = None, kind: str = "json"
    ) -> None:
        """Writer thread only: encode and add one JSON message now (counted under `kind`)."""
        data = encode_json(obj)
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._json_channel(topic)
        if sequence is None:
            sequence = self._seq[cid] = self._seq.get(cid, -1) + 1
        self._add(cid, log_time_ns, data, mcap_sequence(sequence), kind)

    def emit_event(self, log_time_ns: int, level: int | str, robot_id: str | None, code: str, text: str) -> None:
        """Writer thread only: one foxglove.Log message on /log."""
        if isinstance(level, str):
            lv = S.LEVELS.get(level.lower(), 0)
        else:
            lv = int(level) if 0 <= int(level) <= 5 else 0
        msg = {
            "timestamp": stamp(log_time_ns),
            "level": lv,
            "message": f"{code}: {text}" if code else str(text),
            "name": robot_id or "server",
            "file": "",
            "line": 0,
            "code": code or "",
            "robot_id": robot_id,
        }
        self.emit_json(S.LOG_TOPIC, log_time_ns, msg, kind="event")

    def emit_metadata(self, name: str, data: dict[str, Any]) -> None:
        """Writer thread only: one metadata record now."""
        self._mcap.add_metadata(name, {str(k): _meta_value(v) for k, v in data.items()})
        self._dirty = True
        self._count("metadata")

    def _count(self, kind: str) -> None:
        self._written[kind] = self._written.get(kind, 0) + 1

    def _add(self, cid: int, t: int, data: bytes, seq: int, kind: str | None) -> None:
        self._mcap.add_message(cid, t, data, t, seq)
        self._dirty = True
        if self._first_ns is None or t < self._first_ns:
            self._first_ns = t
        if self._last_ns is None or t > self._last_ns:
            self._last_ns = t
        if kind is not None:
            self._count(kind)

    def _schema_id(self, schema: dict[str, Any]) -> int:
        blob = S.schema_bytes(schema)
        key = blob.decode()
        sid = self._schemas.get(key)
        if sid is None:
            sid = self._schemas[key] = self._mcap.register_schema(S.schema_name(schema), "jsonschema", blob)
        return sid

    def _json_channel(self, topic: str) -> int:
        with self._declared_lock:
            decl = self._declared.get(topic)
        if decl is None:
            decl = (S.FIXED.get(topic, S.ANY_JSON), {})
        schema, meta = decl
        cid = self._mcap.register_channel(topic, "json", self._schema_id(schema), meta)
        self._channels[topic] = cid
        return cid

    def _wire_channel(self, direction: str, robot_id: str, unframed: bool) -> int:
        key = (direction, robot_id, unframed)
        cid = self._channels.get(key)
        if cid is None:
            meta = {
                "robot_id": str(robot_id),
                "direction": direction,
                "protocol_version": str(protocol.PROTOCOL_VERSION),
            }
            if unframed:
                topic, enc = S.unframed_topic(direction, robot_id), S.UNFRAMED_ENCODING
                meta["content"] = "bytes given to frame() that are not one length-prefixed frame, verbatim"
            else:
                topic, enc = S.wire_topic(direction, robot_id), S.WIRE_ENCODING
                meta["content"] = "msgpack body of each frame; the 4-byte length prefix is len(data), not stored"
            cid = self._channels[key] = self._mcap.register_channel(topic, enc, 0, meta)
        return cid

    def _handle(self, item: tuple) -> None:
        code = item[0]
        if code == _FRAME:
            _, robot_id, direction, t, data = item
            body = split_frame(data)
            if body is None:
                self._add(self._wire_channel(direction, robot_id, True), t, data, 0, "frame_unframed")
            else:
                _, seq = peek(body)
                self._add(self._wire_channel(direction, robot_id, False), t, body, mcap_sequence(seq), "frame")
        elif code == _CALL:
            _, kind, fn, args = item
            fn(*args)
            self._count(kind)
        elif code == _JSON:
            _, topic, t, obj = item
            self.emit_json(topic, t, obj)
        elif code == _EVENT:
            self.emit_event(*item[1:])
        elif code == _META:
            self.emit_metadata(item[1], item[2])

    def _safe_handle(self, item: tuple) -> None:
        if self._broken:
            self._lost(item)
            return
        try:
            self._handle(item)
        except OSError as err:
            # The disk is gone or full: stop writing, keep draining so the callers never block.
            self._broken = True
            self._error(f"writing {self.path}: {err}")
        except Exception as err:  # noqa: BLE001 - a bad record or deferred call must not end the trace
            self._error(f"{type(err).__name__}: {err}")

    def _lost(self, item: tuple) -> None:
        kind = {_FRAME: "frame", _JSON: "json", _EVENT: "event", _META: "metadata"}.get(item[0])
        if kind is None:
            kind = item[1]
        self._drop(kind)

    def _error(self, text: str) -> None:
        self._error_count += 1
        if len(self._errors) < 5:
            self._errors.append(text)

    def _stats(self, final: bool = False) -> dict[str, Any]:
        dropped = dict(self._dropped)
        return {
            "written": dict(self._written),
            "dropped": dropped,
            "dropped_total": sum(dropped.values()),
            "queue_depth": self._q.qsize(),
            "errors": self._error_count,
            "final": final,
        }

    def _housekeeping(self, now: float) -> None:
        """Every flush_interval: the counters, then close the chunk and hand it to the OS."""
        if self._broken or not self._dirty or now - self._flushed_at < self._flush_interval:
            return
        self._flushed_at = now
        try:
            # The counters go into every chunk, so a killed writer's file still says what it
            # dropped up to its last complete chunk.
            if self._last_ns is not None:
                self.emit_json(S.STATS_TOPIC, self._last_ns, self._stats(), kind="stats")
            self._mcap.flush()
            self._dirty = False
        except OSError as err:
            self._broken = True
            self._error(f"writing {self.path}: {err}")

    def _run(self) -> None:
        clock = time.perf_counter
        self._flushed_at = clock()
        kick = self._kick
        last_kick: float | None = None
        interval: float | None = None  # smoothed time between kicks: the loop's period
        while True:
            kicked = kick.wait(self._wake_interval)
            kick.clear()
            window_end = None
            if kicked and not self._closed:
                t = self._kick_time
                if last_kick is not None and t > last_kick:
                    iv = t - last_kick
                    interval = iv if interval is None else 0.9 * interval + 0.1 * iv
                last_kick = t
                if interval is not None and interval < 0.1:  # a periodic loop is kicking us
                    window_end = t + self._window_fraction * interval
            stop = self._drain(clock, window_end)
            self._housekeeping(clock())
            if stop:
                break
        self._finish()

    def _drain(self, clock: Callable[[], float], window_end: float | None) -> bool:
        """Write what is queued; True when the stop marker came.

        After a kick from a periodic loop, write only until `window_end`, a fraction of the period
        after the kick, and leave the rest for the next window: the loop's next tick then does not
        find us at work (and within the window, slices still end in a pause, for a loop that wakes
        early). A backlog above `catch_up` records ignores the window, so it cannot grow without
        bound.
        """
        get_nowait = self._q.get_nowait
        self._window_end = window_end
        self._slice_end = clock() + self._slice
        qsize = self._q.qsize
        while True:
            if self._window_end is not None and clock() > self._window_end:
                if qsize() < self._catch_up and not self._closed:
                    return False
                self._window_end = None
            try:
                item = get_nowait()
            except queue.Empty:
                return False
            if item is _STOP:
                return True
            self._safe_handle(item)
            self.yield_point()
            # A writer that is behind may never see an empty queue: flush on time anyway.
            self._housekeeping(clock())

    def yield_point(self) -> None:
        """Writer thread only: if this slice is used up, sleep so a waiting loop gets the lock back.

        A real sleep, not sleep(0): a thread that releases the lock and takes it straight back makes
        the waiter start its 5 ms wait over. Deferred functions with much work call this between
        pieces of it. No pauses while closing (nobody is waiting then).
        """
        if time.perf_counter() > self._slice_end and not self._closed:
            time.sleep(self._slice_pause)
            self._slice_end = time.perf_counter() + self._slice

    def _finish(self) -> None:
        stats = self._stats(final=True)
        result: dict[str, Any] = {
            "path": str(self.path),
            "compression": self.compression,
            **stats,
            "error_messages": list(self._errors),
            "duration_s": (self._last_ns - self._first_ns) / 1e9 if self._first_ns is not None else 0.0,
        }
        result.pop("final")
        result.pop("queue_depth")
        try:
            if not self._broken:
                if self._last_ns is not None:
                    self.emit_json(S.STATS_TOPIC, self._last_ns, stats, kind="stats")
                self._mcap.add_metadata(
                    S.META_END,
                    {
                        "written": _meta_value(stats["written"]),
                        "dropped": _meta_value(stats["dropped"]),
                        "dropped_total": str(stats["dropped_total"]),
                        "errors": str(self._error_count),
                        "error_messages": _meta_value(self._errors),
                        "closed_utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
                    },
                )
                self._mcap.finish()
        except OSError as err:
            self._error(f"writing {self.path}: {err}")
            result["errors"] = self._error_count
            result["error_messages"] = list(self._errors)
        finally:
            try:
                self._file.close()
            except OSError:
                pass
        try:
            result["bytes"] = self.path.stat().st_size
        except OSError:
            result["bytes"] = None
        self._result = result

    def _session_metadata(self, given: dict[str, Any]) -> dict[str, str]:
        out = {
            "format": S.TRACE_FORMAT,
            "protocol_version": str(protocol.PROTOCOL_VERSION),
            "software_version": f"mmr {software_version()}",
            "mcap_library": _mcap_library(),
            "python": platform.python_version(),
            "compression": self.compression,
            "frame_storage": "msgpack body; length prefix not stored",
            "created_utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
            # The capture clock is the caller's (normally time.monotonic_ns); this pair relates it
            # to wall time.
            "monotonic_ns_at_open": str(time.monotonic_ns()),
            "wall_ns_at_open": str(time.time_ns()),
            "host": socket.gethostname(),
            "pid": str(os.getpid()),
            "argv": _meta_value(sys.argv),
        }
        for k, v in given.items():
            if k != "format":
                out[str(k)] = _meta_value(v)
        return out


def _mcap_library() -> str:
    return f"mcap-python {software_version('mcap')}"
