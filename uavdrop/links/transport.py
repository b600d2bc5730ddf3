"""Byte streams the links speak over: one interface for sockets, serial ports and in-memory pipes.

A link (MAVLink, Arduino) owns the framing; a :class:`ByteStream` only moves bytes. Real time
uses sockets, serial ports and ptys; fast mode connects the same links through
:func:`memory_pipe`, so the bytes on the wire are the same frames either way.
"""

from __future__ import annotations

import asyncio
from typing import Protocol


class StreamClosedError(ConnectionError):
    """The other end went away (socket closed, port unplugged, pipe closed)."""


class ByteStream(Protocol):
    """A bidirectional, message-preserving-or-not byte stream used from the event loop."""

    def write(self, data: bytes) -> None:
        """Queue ``data`` for sending without blocking; raises StreamClosedError when closed."""

    async def read(self) -> bytes:
        """Wait for the next chunk of received bytes. Raises StreamClosedError when closed."""

    def close(self) -> None:
        """Close the stream; pending and later reads raise StreamClosedError."""


class MemoryStream:
    """One end of an in-memory pipe; see :func:`memory_pipe`."""

    def __init__(self) -> None:
        self._inbox: asyncio.Queue[bytes | None] = asyncio.Queue()
        self._peer: MemoryStream | None = None
        self._closed = False

    def write(self, data: bytes) -> None:
        """Deliver ``data`` to the peer's next read."""
        if self._closed or self._peer is None or self._peer._closed:
            raise StreamClosedError("memory pipe closed")
        self._peer._inbox.put_nowait(bytes(data))

    async def read(self) -> bytes:
        """Next chunk the peer wrote."""
        if self._closed:
            raise StreamClosedError("memory pipe closed")
        chunk = await self._inbox.get()
        if chunk is None:
            raise StreamClosedError("memory pipe closed")
        return chunk

    def close(self) -> None:
        """Close both directions: the peer's pending read raises StreamClosedError too."""
        if self._closed:
            return
        self._closed = True
        self._inbox.put_nowait(None)
        if self._peer is not None and not self._peer._closed:
            self._peer._inbox.put_nowait(None)


def memory_pipe() -> tuple[MemoryStream, MemoryStream]:
    """Two connected in-memory stream ends: what one writes, the other reads."""
    a, b = MemoryStream(), MemoryStream()
    a._peer, b._peer = b, a
    return a, b
