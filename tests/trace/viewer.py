"""A Foxglove-protocol viewer for the live view's tests and benchmarks/bench_live_loop.py: connects to
127.0.0.1 (retrying while the trace worker starts its server), subscribes to every channel advertised
and hands each message on, until told to stop or the view closes."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import time
from collections.abc import Callable

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def watch(port: int, stop, on_message: Callable[[str, int, bytes], None], *, connect_attempts: int,
          poll_s: float, for_s: float | None = None) -> tuple[int, int] | None:
    """Blocks; on_message(topic, log_time_ns, payload) per binary message. Connection attempts are 50 ms
    apart; `stop` (a threading or multiprocessing Event) is looked at every poll_s. `for_s`: leave after
    that long connected. Returns when it was connected (monotonic ns, from connected to closed), or None
    if it never connected."""

    async def main() -> tuple[int, int] | None:
        for _ in range(connect_attempts):
            if stop.is_set():
                return None
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
                break
            except OSError:
                await asyncio.sleep(0.05)
        else:
            return None
        chans: dict[int, str] = {}
        t_in = time.monotonic_ns()
        leave = None if for_s is None else t_in + round(for_s * 1e9)
        async with ws:
            while not stop.is_set():
                wait_s = poll_s if leave is None else min(poll_s, (leave - time.monotonic_ns()) * 1e-9)
                if wait_s <= 0:
                    break
                try:
                    raw = await asyncio.wait_for(ws.recv(), wait_s)
                except TimeoutError:
                    continue
                except (websockets.ConnectionClosed, OSError):  # the run ended and the worker closed the view
                    break
                if isinstance(raw, str):
                    m = json.loads(raw)
                    if m["op"] == "advertise":
                        new = {c["id"]: c["topic"] for c in m["channels"]}
                        chans.update(new)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": i, "channelId": i} for i in new]}))
                    continue
                _, sid, log_time = struct.unpack_from("<BIQ", raw)
                on_message(chans.get(sid, str(sid)), log_time, raw[13:])
        return t_in, time.monotonic_ns()

    return asyncio.run(main())
