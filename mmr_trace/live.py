"""Live view: a run's derived channels over the Foxglove WebSocket protocol, while it runs.

`LiveView.start(host, port, robots=..., box=...)` starts a WebSocket server (the maintained
`foxglove-sdk` package, its own `foxglove.Context`, bound to 127.0.0.1 unless told otherwise) that
Foxglove connects to with *Open connection -> Foxglove WebSocket -> ws://127.0.0.1:8765*. It
publishes the trace's JSON channels under the trace's names and schemas (docs/traces.md), so the
layouts in docs/layouts work live and on a file alike:

- `/robots/<id>/joint_states`, `/robots/<id>/control` (references, errors, torques), `/tf`,
  `/timing`, `/run/summary`: as the recorder emits them;
- `/log`: every event (never rate limited);
- `/scene/tf`, `/scene/entities`: the 3D scene of mmr_trace/scene.py (robots' links, the box),
  computed from each tick's control rows.

Where it runs: in the trace worker process (mmr_server/trace_worker.py), never in the control
loop's. `LiveTee(writer, live)` is a stand-in for the worker's `TraceWriter` that `RunRecorder`
writes through: it forwards everything to the writer (or, with `writer=None`, runs the recorder's
deferred work itself, for a live view without a trace file) and copies the derived messages to the
live view. The loop's side is unchanged: the same frames/ticks/events down the same pipe.

Rates: a control tick is 2.8 ms (357 Hz), faster than any viewer draws. Each topic is published at
most `max_rate_hz` (default `DEFAULT_RATE_HZ`, 60: a display's frame rate) by its log time: the first
message, then each one at least 1/rate after the last published one (`RateGate`). `/log`,
`/scene/entities` and `/run/summary` are never thinned. Nothing is encoded for a topic that no
client subscribes to (the SDK tells: `Channel.has_sinks()`). A recorded MCAP trace keeps every tick.

A live view without a trace file (`--live` alone) thins at the source: the server's handle
(mmr_server/trace_worker.py) hands the worker one tick record per 1/rate and no wire frames,
the worker builds only those ticks' rows (no backfill) and none while no client subscribes to a
per-tick channel (`LiveTee.wants_ticks`). The loop's cost of a live view is then one comparison
per tick and a pipe write per 1/rate.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from typing import Any

from . import schemas as S
from .scene import ENTITIES_TOPIC, SCENE_TF_TOPIC, SCHEMAS, BoxSpec, Scene
from .writer import encode_json  # the trace's JSON rules, shared

__all__ = [
    "DEFAULT_HOST", "DEFAULT_PORT", "DEFAULT_RATE_HZ", "LiveTee", "LiveUnavailable", "LiveView", "RateGate",
    "parse_live_address",
]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's default WebSocket port
DEFAULT_RATE_HZ = 60.0  # per topic: a display's frame rate; a plot or a 3D panel draws no faster
NEVER_THINNED = frozenset({S.LOG_TOPIC, ENTITIES_TOPIC, S.SUMMARY_TOPIC})
#: The topics written once per control tick (what the source-side thinning and `wants_ticks` are about).
PER_TICK_FIXED = (S.TF_TOPIC, S.TIMING_TOPIC, SCENE_TF_TOPIC)
_ENTITIES_EVERY_NS = 2_000_000_000  # re-send the scene's primitives for viewers that join late


class RateGate:
    """At most `rate_hz` per key by the messages' own time stamps: the first message of a key, then
    each one at least 1/rate after the last one let through (a stamp going backwards passes and
    restarts the key's gap). `rate_hz` <= 0: everything passes. No clock of its own: the caller's
    stamps (log times) decide, so tests drive it with any sequence of times.
    """

    __slots__ = ("min_gap_ns", "_last")

    def __init__(self, rate_hz: float):
        self.min_gap_ns = 0 if rate_hz <= 0 else round(1e9 / rate_hz)
        self._last: dict[Any, int] = {}

    def due(self, t_ns: int, key: Any = None) -> bool:
        last = self._last.get(key)
        if last is not None and 0 <= t_ns - last < self.min_gap_ns:
            return False
        self._last[key] = t_ns
        return True


class LiveUnavailable(RuntimeError):
    """--live was asked for but cannot be provided (foxglove-sdk missing, or the port is taken)."""


def parse_live_address(text: str | None) -> tuple[str, int]:
    """`--live [HOST:PORT]`: "" or None -> 127.0.0.1:8765; "9000" -> 127.0.0.1:9000; "0.0.0.0:9000"."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--live {text!r}: expected HOST:PORT or PORT") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--live {text!r}: port out of range")
    return (host.strip("[]") or DEFAULT_HOST), p


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def log_message(log_time_ns: int, level: int | str, robot_id: str | None, code: str, text: str) -> dict[str, Any]:
    """One foxglove.Log message, as TraceWriter.emit_event writes it to the trace's /log."""
    if isinstance(level, str):
        lv = S.LEVELS.get(level.lower(), 0)
    else:
        lv = int(level) if 0 <= int(level) <= 5 else 0
    return {
        "timestamp": _stamp(log_time_ns),
        "level": lv,
        "message": f"{code}: {text}" if code else str(text),
        "name": robot_id or "server",
        "file": "",
        "line": 0,
        "code": code or "",
        "robot_id": robot_id,
    }


class LiveView:
    """The WebSocket server and its channels. Thread-safe: publish from any thread."""

    def __init__(self, server, context, *, scene: Scene | None, max_rate_hz: float):
        import foxglove

        self._fox = foxglove
        self._server = server
        self._context = context
        self._scene = scene
        self.max_rate_hz = max_rate_hz
        self._gate = RateGate(max_rate_hz)
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._last_entities_ns: int | None = None
        self.published: dict[str, int] = {}
        self.thinned: dict[str, int] = {}
        self.errors = 0
        self.notes: list[str] = []
        for topic, schema in S.FIXED.items():
            self.declare(topic, schema)
        if scene is not None:
            for topic, schema in SCHEMAS.items():
                self.declare(topic, schema)

    @classmethod
    def start(
        cls,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        robots: dict[str, Any] | None = None,
        box: BoxSpec | None = None,
        max_rate_hz: float = DEFAULT_RATE_HZ,
        name: str = "mmr",
        backlog: int = 1024,
    ) -> LiveView:
        """Start serving on host:port (port 0: any free port, see `.port`).

        `robots` maps robot id -> RobotDescription for the 3D scene (none: no scene channels).
        `backlog`: messages queued per client; a slower client loses the oldest (the SDK's rule).
        """
        try:
            import foxglove
        except ImportError as err:
            raise LiveUnavailable(f"--live needs the foxglove-sdk package (pip install 'mmr[live]'): {err}") from None
        ctx = foxglove.Context()
        try:
            server = foxglove.start_server(name=name, host=host, port=port, context=ctx, message_backlog_size=backlog)
        except Exception as err:  # noqa: BLE001 - the SDK raises its own error type for a taken port
            raise LiveUnavailable(f"--live {host}:{port}: cannot start the WebSocket server: {err}") from None
        scene = Scene(robots, box) if robots else None
        return cls(server, ctx, scene=scene, max_rate_hz=max_rate_hz)

    @classmethod
    def for_plan(cls, plan, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, **kw: Any) -> LiveView:
        """`start` for a server GroupPlan: its robots' descriptions and, in the sync scenario, the box."""
        from .scene import box_from_scenario

        robots = {r.robot_id: r.model.desc for r in plan.robots}
        live = cls.start(host, port, robots=robots, box=box_from_scenario(plan.scenario), **kw)
        # Advertise the per-robot channels now, so a viewer that connects before the run sees them
        # (RunRecorder declares the same topics with the same schemas when the run starts).
        for rid in robots:
            meta = {"robot_id": rid}
            live.declare(S.robot_topic(rid, "control"), S.CONTROL_TICK, meta)
            live.declare(S.robot_topic(rid, "joint_states"), S.JOINT_STATE, meta)
        return live

    @classmethod
    def for_trace(cls, trace, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, **kw: Any) -> LiveView:
        """`start` for replaying a recorded trace: its robots (drawn as the youBot), its box, its channels."""
        from .scene import box_of_trace, trace_descriptions

        robots, notes = trace_descriptions(trace)
        live = cls.start(host, port, robots=robots, box=box_of_trace(trace), **kw)
        live.notes = notes
        for rid in robots:
            live.declare(S.robot_topic(rid, "control"), S.CONTROL_TICK, {"robot_id": rid})
            live.declare(S.robot_topic(rid, "joint_states"), S.JOINT_STATE, {"robot_id": rid})
        return live

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    # ------------------------------------------------------------------ publishing

    def declare(self, topic: str, schema: dict[str, Any], metadata: dict[str, str] | None = None) -> None:
        """Advertise a JSON channel with its JSON Schema (clients see it before its first message)."""
        with self._lock:
            if topic in self._channels or self._closed:
                return
            fox = self._fox
            self._channels[topic] = fox.Channel(
                topic,
                schema=fox.Schema(name=S.schema_name(schema), encoding="jsonschema", data=S.schema_bytes(schema)),
                message_encoding="json",
                context=self._context,
                metadata={**{k: str(v) for k, v in (metadata or {}).items()}, **self._rate_note(topic)},
            )

    def _rate_note(self, topic: str) -> dict[str, str]:
        """The channel metadata that says how a topic is thinned (a viewer's info; the file has all)."""
        if topic in NEVER_THINNED or self.max_rate_hz <= 0:
            return {"max_rate_hz": "unlimited"}
        return {"max_rate_hz": f"{self.max_rate_hz:g}",
                "thinned": "by log time, live view only; the trace has every tick"}

    def _due(self, topic: str, t_ns: int) -> Any | None:
        """The channel if this message should go out now, else None (counted as thinned)."""
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None or self._closed or not ch.has_sinks():
                return None
            if topic not in NEVER_THINNED and not self._gate.due(t_ns, topic):
                self.thinned[topic] = self.thinned.get(topic, 0) + 1
                return None
            self.published[topic] = self.published.get(topic, 0) + 1
            return ch

    def watched(self, topics) -> bool:
        """True if a client subscribes to at least one of these (declared) topics now."""
        chans = self._channels
        return not self._closed and any(t in chans and chans[t].has_sinks() for t in topics)

    def publish_json(self, topic: str, log_time_ns: int, obj: Any) -> bool:
        """One message on a declared topic (undeclared topics get the generic schema). True if sent."""
        if topic not in self._channels:
            self.declare(topic, S.FIXED.get(topic, S.ANY_JSON))
        ch = self._due(topic, log_time_ns)
        if ch is None:
            return False
        try:
            data = encode_json(obj)  # NaN or inf: null, as the trace writes them
        except TypeError:
            self.errors += 1
            return False
        ch.log(data, log_time=log_time_ns)
        return True

    def publish_log(self, log_time_ns: int, level: int | str, robot_id: str | None, code: str, text: str) -> bool:
        """An event on /log (foxglove.Log, the trace's format)."""
        return self.publish_json(S.LOG_TOPIC, log_time_ns, log_message(log_time_ns, level, robot_id, code, text))

    def publish_tick(self, t_ns: int, rows: dict[str, tuple]) -> bool:
        """The 3D scene at one tick: rows = {robot id: (q, ee, stage)} (the control channel's fields)."""
        if self._scene is None:
            return False
        if self._last_entities_ns is None or not 0 <= t_ns - self._last_entities_ns < _ENTITIES_EVERY_NS:
            if self.publish_json(ENTITIES_TOPIC, t_ns, self._scene.entities(t_ns)):
                self._last_entities_ns = t_ns
        if self._due(SCENE_TF_TOPIC, t_ns) is None:
            return False
        self._channels[SCENE_TF_TOPIC].log(encode_json(self._scene.transforms(t_ns, rows)), log_time=t_ns)
        return True

    def rates(self, duration_s: float) -> dict[str, float]:
        """Messages per second published per topic over `duration_s` (for the closing note)."""
        return {t: n / duration_s for t, n in sorted(self.published.items())} if duration_s > 0 else {}

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._server.stop()
        finally:
            for ch in self._channels.values():
                ch.close()


class LiveTee:
    """What `RunRecorder` writes through in the trace worker: the TraceWriter, plus the live view.

    Forwards every call to `writer` and copies the derived channels (emit_json, events) to `live`;
    from the control rows of each tick it publishes the 3D scene. With `writer=None` it stands in
    for the writer itself (deferred work runs at once, frames are not kept): a live view without
    a trace file.
    """

    def __init__(self, writer, live: LiveView):
        self._w = writer
        self.live = live
        self._control_topics: dict[str, str] = {}  # topic -> robot id
        self._tick_topics: list[str] = list(PER_TICK_FIXED)
        self._rows: dict[str, tuple] = {}
        self._row_k: int | None = None
        self.frames_seen = 0

    def wants_ticks(self) -> bool:
        """Whether building a tick's rows serves anyone: a trace file (always), else a client
        subscribed to one of the per-tick channels (robots' rows, /tf, /timing, the scene's tf)."""
        return self._w is not None or self.live.watched(self._tick_topics)

    def __getattr__(self, name: str) -> Any:
        if self._w is None:
            raise AttributeError(name)
        return getattr(self._w, name)

    # RunRecorder's writer interface ---------------------------------------------------------

    def declare_json(self, topic: str, schema: dict[str, Any], *, metadata: dict[str, str] | None = None) -> None:
        self.live.declare(topic, schema, metadata)
        rid = (metadata or {}).get("robot_id")
        if rid is not None and topic == S.robot_topic(rid, "control"):
            self._control_topics[topic] = rid
        if rid is not None and topic not in self._tick_topics:
            self._tick_topics.append(topic)  # the robot's control and joint states
        if self._w is not None:
            self._w.declare_json(topic, schema, metadata=metadata)

    def emit_json(self, topic: str, log_time_ns: int, obj: Any, *, sequence: int | None = None, kind: str = "json"):
        if self._w is not None:
            self._w.emit_json(topic, log_time_ns, obj, sequence=sequence, kind=kind)
        self.live.publish_json(topic, log_time_ns, obj)
        rid = self._control_topics.get(topic)
        if rid is not None:
            k = obj.get("k")
            if k != self._row_k:
                self._rows, self._row_k = {}, k
            self._rows[rid] = (obj.get("q"), obj.get("ee"), obj.get("stage"))
        elif topic == S.TF_TOPIC and self._rows:
            # RunRecorder writes /tf once per tick, after every robot's control row.
            self.live.publish_tick(log_time_ns, self._rows)

    def emit_event(self, log_time_ns: int, level, robot_id: str | None, code: str, text: str) -> None:
        if self._w is not None:
            self._w.emit_event(log_time_ns, level, robot_id, code, text)
        self.live.publish_log(log_time_ns, level, robot_id, code, text)

    def event(self, log_time_ns: int, level, robot_id: str | None, code: str, text: str) -> None:
        """Events from the loop (queued by the writer, which then writes them itself)."""
        if self._w is not None:
            self._w.event(log_time_ns, level, robot_id, code, text)
        self.live.publish_log(log_time_ns, level, robot_id, code, text)

    # Without a writer: the few calls RunRecorder and the worker make, done here -------------

    def frame(self, robot_id: str, direction: str, capture_ns: int, data: bytes) -> None:
        if self._w is not None:
            self._w.frame(robot_id, direction, capture_ns, data)
        else:
            self.frames_seen += 1

    def defer(self, kind: str, fn: Callable[..., None], args: tuple = ()) -> bool:
        if self._w is not None:
            return self._w.defer(kind, fn, args)
        fn(*args)
        return True

    def defer_blocking(self, kind: str, fn: Callable[..., None], args: tuple = ()) -> None:
        if self._w is not None:
            self._w.defer_blocking(kind, fn, args)
        else:
            fn(*args)

    def kick(self) -> None:
        if self._w is not None:
            self._w.kick()

    def yield_point(self) -> None:
        if self._w is not None:
            self._w.yield_point()

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        if self._w is not None:
            self._w.add_metadata(name, data)

    def emit_metadata(self, name: str, data: dict[str, Any]) -> None:
        if self._w is not None:
            self._w.emit_metadata(name, data)

    def close(self) -> dict[str, Any]:
        """Close the writer (its counts) but not the live view: the caller closes that after the run."""
        out = dict(self._w.close()) if self._w is not None else {"written": {}, "dropped": {}, "dropped_total": 0}
        out["live"] = {"published": dict(self.live.published), "thinned": dict(self.live.thinned)}
        return out


def replay(trace, live: LiveView, *, speed: float = 1.0, clock=None, sleep=None) -> dict[str, int]:
    """Publish a recorded trace's derived channels (and its 3D scene) into `live`, in recording order.

    `speed` 1.0 paces by the trace's log times (2.0 twice as fast); 0 publishes as fast as it can.
    `clock`/`sleep` default to time.monotonic/time.sleep (tests pass virtual ones). Returns the
    number of messages read per topic.
    """
    import time

    from .reader import TraceMessage

    clock = clock or time.monotonic
    sleep = sleep or time.sleep
    robots = {}
    run = trace.run or {}
    for r in run.get("robots", []) if isinstance(run.get("robots"), list) else []:
        robots[r.get("control_topic", S.robot_topic(r["id"], "control"))] = r["id"]
        for what, schema in (("control", S.CONTROL_TICK), ("joint_states", S.JOINT_STATE)):
            live.declare(S.robot_topic(r["id"], what), schema, {"robot_id": r["id"]})
    wanted = {S.TF_TOPIC, S.TIMING_TOPIC, S.LOG_TOPIC, S.SUMMARY_TOPIC} | set(robots)
    wanted |= {S.robot_topic(rid, "joint_states") for rid in robots.values()}
    counts: dict[str, int] = {}
    rows: dict[str, tuple] = {}
    row_k = None
    t0_log = t0_wall = None
    m: TraceMessage
    for m in trace.messages(wanted.__contains__):
        if speed > 0:
            if t0_log is None:
                t0_log, t0_wall = m.log_time, clock()
            ahead = (m.log_time - t0_log) / 1e9 / speed - (clock() - t0_wall)
            if ahead > 0:
                sleep(ahead)
        obj = json.loads(m.data)
        counts[m.topic] = counts.get(m.topic, 0) + 1
        live.publish_json(m.topic, m.log_time, obj)
        rid = robots.get(m.topic)
        if rid is not None:
            if obj.get("k") != row_k:
                rows, row_k = {}, obj.get("k")
            rows[rid] = (obj.get("q"), obj.get("ee"), obj.get("stage"))
        elif m.topic == S.TF_TOPIC and rows:
            live.publish_tick(m.log_time, rows)
    return counts
