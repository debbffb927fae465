"""The live view's public port: a validating front for the Foxglove SDK's WebSocket server.

The SDK's server (foxglove-sdk 0.30, the newest release) answers a bad client frame with an
error status and offers no way to close a client, so a client that sends junk stays
connected for as long as it likes. :class:`Front` serves the public address with the
``websockets`` library and relays every client, frame for frame, to the SDK's server on an
internal 127.0.0.1 port: server frames go out unchanged, and a client frame that is not a
valid Foxglove client operation *for this server* (:func:`junk`) closes that client (code
1008, policy violation) and its relay. The other clients, the view and the swarm do not see
it. The server advertises no capability (no client publishing, parameters, services, assets
or connection graph), so the valid client operations are ``subscribe`` and ``unsubscribe``
(Foxglove WebSocket protocol v1), as JSON text; every binary frame is junk here.

The front runs its own asyncio loop in a daemon thread; :meth:`Front.close` stops it and
closes every client.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import logging
import threading
from typing import Any

SUBPROTOCOL = "foxglove.sdk.v1"
MAX_FRAME = 1 << 16  # a client frame larger than this closes the client (1009)

_quiet = logging.getLogger("lmswarm.foxglove_front")  # handshake noise (port probes) muted
_quiet.addHandler(logging.NullHandler())
_quiet.propagate = False


def _uints(v: Any) -> bool:
    return isinstance(v, list) and all(
        isinstance(t, int) and not isinstance(t, bool) and 0 <= t < 2**32 for t in v
    )


def junk(frame: str | bytes) -> str | None:
    """Why ``frame`` is not a valid client operation for the live view, or None if it is:
    ``{"op": "subscribe", "subscriptions": [{"id": u32, "channelId": u32}, ...]}`` or
    ``{"op": "unsubscribe", "subscriptionIds": [u32, ...]}``."""
    if isinstance(frame, bytes):
        return "binary frames: this server takes no client data"
    try:
        m = json.loads(frame)
    except ValueError:
        return "not JSON"
    if not isinstance(m, dict):
        return "not a JSON object"
    op = m.get("op")
    if op == "subscribe":
        subs = m.get("subscriptions")
        ok = isinstance(subs, list) and all(
            isinstance(s, dict) and _uints([s.get("id"), s.get("channelId")]) for s in subs
        )
        return None if ok else "subscribe needs subscriptions [{id, channelId}]"
    if op == "unsubscribe":
        return None if _uints(m.get("subscriptionIds")) else "unsubscribe needs subscriptionIds"
    return f"op {op!r} is not served here (subscribe, unsubscribe)"


class Front:
    """The public WebSocket server at host:port (port 0: any free one, see :attr:`port`),
    relaying each client to ``ws://127.0.0.1:inner_port``. Raises OSError if it cannot
    bind."""

    def __init__(self, host: str, port: int, inner_port: int):
        self.inner = f"ws://127.0.0.1:{inner_port}"
        self.dropped = 0  # clients closed for junk
        self.loop = asyncio.new_event_loop()
        ready: concurrent.futures.Future[int] = concurrent.futures.Future()
        self.thread = threading.Thread(
            target=self._run, args=(host, port, ready), name="foxglove-front", daemon=True
        )
        self.thread.start()
        self.port = ready.result(timeout=30)

    def _run(self, host: str, port: int, ready: concurrent.futures.Future[int]) -> None:
        from websockets.asyncio.server import serve

        async def start():
            return await serve(
                self._client,
                host,
                port,
                subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                compression=None,
                max_size=MAX_FRAME,
                logger=_quiet,
            )

        asyncio.set_event_loop(self.loop)
        try:
            self.server = self.loop.run_until_complete(start())
        except BaseException as e:  # a bind failure: raised in the caller's thread
            ready.set_exception(e)
            self.loop.close()
            return
        ready.set_result(self.server.sockets[0].getsockname()[1])
        self.loop.run_forever()
        pending = asyncio.all_tasks(self.loop)
        for t in pending:
            t.cancel()
        self.loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
        self.loop.close()

    async def _client(self, ws) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed

        if ws.subprotocol != SUBPROTOCOL:
            await ws.close(1002, f"subprotocol {SUBPROTOCOL} only")
            return
        try:
            async with connect(
                self.inner,
                subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                compression=None,
                max_size=None,
                logger=_quiet,
            ) as up:
                down = asyncio.ensure_future(self._down(up, ws))
                try:
                    async for frame in ws:
                        why = junk(frame)
                        if why is not None:
                            self.dropped += 1
                            await ws.close(1008, why[:120])
                            break
                        await up.send(frame)
                finally:
                    down.cancel()
                    with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
                        await down
        except (ConnectionClosed, OSError):
            pass
        with contextlib.suppress(ConnectionClosed, OSError):
            await ws.close()

    @staticmethod
    async def _down(up, ws) -> None:
        """The SDK server's frames to the client, unchanged; when it closes, so does the
        client."""
        from websockets.exceptions import ConnectionClosed

        with contextlib.suppress(ConnectionClosed):
            async for frame in up:
                await ws.send(frame)
        with contextlib.suppress(ConnectionClosed, OSError):
            await ws.close()

    async def _close(self) -> None:
        self.server.close()  # and every client connection
        await self.server.wait_closed()

    def close(self) -> None:
        """Close every client and stop serving."""
        if self.loop.is_closed():
            return
        fut = asyncio.run_coroutine_threadsafe(self._close(), self.loop)
        with contextlib.suppress(Exception):
            fut.result(timeout=10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)
