"""A minimal Foxglove WebSocket protocol client on the ``websockets`` package (not the SDK), for the live
view's tests and ``bench.runtime --live``: it reads the advertisements, subscribes, and collects message data per
topic."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
from collections import defaultdict
from dataclasses import dataclass, field

import websockets

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


@dataclass
class Received:
    channels: dict[int, dict] = field(default_factory=dict)  # channel id -> advertisement
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=lambda: defaultdict(list))  # topic -> (t, data)

    def topics(self) -> set[str]:
        return {c["topic"] for c in self.channels.values()}


async def collect(url: str, seconds: float, want: set[str] | None = None) -> Received:
    """Connect, subscribe to every channel advertised (or those in ``want``) and collect for ``seconds``."""
    got = Received()
    subs: dict[int, str] = {}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while (left := end - loop.time()) > 0:
            try:
                msg = await asyncio.wait_for(ws.recv(), left)
            except (TimeoutError, websockets.exceptions.ConnectionClosed):  # time is up, or the server stopped
                break
            if isinstance(msg, str):
                body = json.loads(msg)
                if body.get("op") == "advertise":
                    new = []
                    for ch in body["channels"]:
                        got.channels[ch["id"]] = ch
                        if (want is None or ch["topic"] in want) and ch["id"] not in subs.values():
                            sub_id = len(subs) + 1
                            subs[sub_id] = ch["topic"]
                            new.append({"id": sub_id, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            if msg[0] == MESSAGE_DATA:
                sub_id, t = struct.unpack_from("<IQ", msg, 1)
                got.messages[subs[sub_id]].append((t, bytes(msg[13:])))
    return got


class BackgroundClient:
    """``collect`` in a thread of its own (while the code under test runs in the caller's)."""

    def __init__(self, url: str, seconds: float, want: set[str] | None = None) -> None:
        self.result: Received | None = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(url, seconds, want), daemon=True)
        self._thread.start()

    def _run(self, url: str, seconds: float, want: set[str] | None) -> None:
        try:
            self.result = asyncio.run(collect(url, seconds, want))
        except BaseException as exc:  # noqa: BLE001 - re-raised by join()
            self.error = exc

    def join(self, timeout: float = 60.0) -> Received:
        self._thread.join(timeout)
        if self.error is not None:
            raise self.error
        assert self.result is not None, "client did not finish"
        return self.result
