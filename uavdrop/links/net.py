"""Byte streams over UDP, TCP and serial ports, opened from pymavlink-style URLs.

Every stream implements :class:`uavdrop.links.transport.ByteStream` on asyncio transports (datagram
endpoints, TCP streams, ``loop.add_reader`` on a serial port's file descriptor): nothing here
blocks the loop. Both ends of a link use this module: the simulated autopilot listens
(``udpin:``/``tcpin:``) and the application connects (``udpout:``/``tcp:``), or the other way.

URL forms (as ``pymavlink.mavutil.mavlink_connection`` reads them):

- ``udpin:HOST:PORT`` (and ``udp:HOST:PORT``, pymavlink's default for ``udp:``): bind and listen;
  replies go to the last sender, and writes before anyone has sent are dropped.
- ``udpout:HOST:PORT``: send to HOST:PORT from an ephemeral local port; replies are read.
- ``tcp:HOST:PORT``: TCP client.
- ``tcpin:HOST:PORT``: TCP server for one peer at a time (a new connection replaces the old one;
  writes with no peer are dropped).
- ``/dev/DEVICE`` (baud from the argument) or ``serial:/dev/DEVICE:BAUD``: a serial port.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from dataclasses import dataclass
from typing import Literal

import serial
import structlog

from uavdrop.links.transport import StreamClosedError

log = structlog.get_logger(__name__)

ACCEPTED_FORMS = (
    "udpin:HOST:PORT, udp:HOST:PORT (listen), udpout:HOST:PORT (send), tcp:HOST:PORT (client), "
    "tcpin:HOST:PORT (server), /dev/DEVICE or serial:/dev/DEVICE:BAUD"
)
_READ_CHUNK = 4096
RECONNECT_S = 0.5
"""how often a TCP client whose server closed the connection tries to connect again [s]"""

Kind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]


@dataclass(frozen=True)
class StreamUrl:
    """A parsed stream URL: its kind and either host and port or a serial device and baud."""

    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def parse_url(url: str, baud: int = 115200) -> StreamUrl:
    """Parse ``url`` (forms in the module doc); raises ValueError naming the URL and the forms."""

    def bad(why: str) -> ValueError:
        return ValueError(f"stream URL {url!r}: {why}; accepted forms: {ACCEPTED_FORMS}")

    if url.startswith("/dev/"):
        return StreamUrl("serial", device=url, baud=baud)
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise bad("no scheme")
    if scheme == "serial":
        device, _, baud_text = rest.rpartition(":")
        if not device.startswith("/"):
            raise bad("serial needs a device path and a baud rate")
        if not baud_text.isdigit() or int(baud_text) <= 0:
            raise bad(f"baud {baud_text!r} is not a positive integer")
        return StreamUrl("serial", device=device, baud=int(baud_text))
    kinds: dict[str, Kind] = {
        "udpin": "udpin",
        "udp": "udpin",
        "udpout": "udpout",
        "tcp": "tcp",
        "tcpin": "tcpin",
    }
    if scheme not in kinds:
        raise bad(f"unknown scheme {scheme!r}")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise bad(f"port {port_text!r} is not an integer in 0..65535")
    kind = kinds[scheme]
    if not host:
        if kind in ("udpout", "tcp"):
            raise bad("a host to connect to is needed")
        host = "0.0.0.0"  # noqa: S104 - listening on all interfaces is what the URL asks
    return StreamUrl(kind, host=host, port=int(port_text))


class _Inbox:
    """Received chunks waiting for ``read()``; ``None`` marks the end of the stream."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.closed = False
        self._queue: asyncio.Queue[bytes | None] = asyncio.Queue()

    def put(self, data: bytes) -> None:
        if not self.closed:
            self._queue.put_nowait(data)

    def end(self) -> None:
        if not self.closed:
            self.closed = True
            self._queue.put_nowait(None)

    async def get(self) -> bytes:
        if self.closed and self._queue.empty():
            raise StreamClosedError(f"{self.name} closed")
        chunk = await self._queue.get()
        if chunk is None:
            self._queue.put_nowait(None)  # keep later reads failing too
            raise StreamClosedError(f"{self.name} closed")
        return chunk


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, stream: UdpStream) -> None:
        self.stream = stream

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        self.stream._received(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # ICMP "port unreachable" while the peer is not listening yet: keep trying.
        log.debug("udp error", stream=self.stream.name, error=str(exc))

    def connection_lost(self, exc: Exception | None) -> None:
        self.stream._inbox.end()


class UdpStream:
    """A UDP socket: listening (replies to the last sender) or sending to a fixed peer."""

    def __init__(self, name: str, peer: tuple[str, int] | None, follow_sender: bool) -> None:
        self.name = name
        self._peer = peer
        self._follow_sender = follow_sender
        self._inbox = _Inbox(name)
        self._transport: asyncio.DatagramTransport | None = None

    @classmethod
    async def open(cls, url: StreamUrl, name: str) -> UdpStream:
        """Bind (udpin) or connect (udpout) a datagram endpoint for ``url``."""
        loop = asyncio.get_running_loop()
        listen = url.kind == "udpin"
        stream = cls(name, None if listen else (url.host, url.port), follow_sender=listen)
        if listen:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(stream), local_addr=(url.host, url.port)
            )
        else:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(stream), remote_addr=(url.host, url.port)
            )
        stream._transport = transport
        return stream

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound (host, port); port is the ephemeral one the OS chose for port 0."""
        assert self._transport is not None
        host, port = self._transport.get_extra_info("sockname")[:2]
        return str(host), int(port)

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self._follow_sender:
            self._peer = addr
        self._inbox.put(data)

    def write(self, data: bytes) -> None:
        """Send one datagram to the peer (dropped while a listening socket has none yet)."""
        if self._inbox.closed or self._transport is None:
            raise StreamClosedError(f"{self.name} closed")
        if self._follow_sender:
            if self._peer is not None:
                self._transport.sendto(data, self._peer)
        else:
            self._transport.sendto(data)

    async def read(self) -> bytes:
        """The next received datagram."""
        return await self._inbox.get()

    def close(self) -> None:
        """Close the socket; reads raise StreamClosedError."""
        self._inbox.end()
        if self._transport is not None:
            self._transport.close()


class TcpStream:
    """A TCP client connection, or a server that talks to its latest peer.

    A client whose server closes the connection (ArduCopter SITL rebooting, a MAVLink router
    restarting) connects again every RECONNECT_S until it succeeds or is closed; meanwhile
    writes are dropped and reads wait, as on a serial line that went quiet.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._inbox = _Inbox(name)
        self._writer: asyncio.StreamWriter | None = None
        self._server: asyncio.Server | None = None
        self._pump: asyncio.Task[None] | None = None
        self._url: StreamUrl | None = None
        self.reconnects = 0
        """connections made again after the server closed one"""

    @classmethod
    async def open(cls, url: StreamUrl, name: str) -> TcpStream:
        """Connect to (tcp) or listen on (tcpin) ``url``."""
        stream = cls(name)
        if url.kind == "tcp":
            stream._url = url
            reader, writer = await asyncio.open_connection(url.host, url.port)
            stream._attach(reader, writer)
        else:
            stream._server = await asyncio.start_server(stream._accept, url.host, url.port)
        return stream

    @property
    def local_address(self) -> tuple[str, int]:
        """The listening (server) or local (client) (host, port)."""
        if self._server is not None:
            host, port = self._server.sockets[0].getsockname()[:2]
        else:
            assert self._writer is not None
            host, port = self._writer.get_extra_info("sockname")[:2]
        return str(host), int(port)

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._inbox.closed:
            writer.close()
            return
        if self._writer is not None:
            log.info("tcp peer replaced", stream=self.name)
            self._writer.close()
        self._attach(reader, writer)

    def _attach(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._pump is not None:
            self._pump.cancel()
        self._writer = writer
        self._pump = asyncio.create_task(self._read_peer(reader, writer))

    async def _read_peer(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while data := await reader.read(_READ_CHUNK):
                self._inbox.put(data)
        except OSError as exc:
            log.info("tcp peer lost", stream=self.name, error=str(exc))
        if self._writer is writer:
            self._writer = None
        writer.close()
        if self._url is not None:  # a client: connect again
            await self._reconnect(self._url)

    async def _reconnect(self, url: StreamUrl) -> None:
        """Connect to the client's ``url`` again, every RECONNECT_S, until connected or closed."""
        log.warning("tcp connection lost: reconnecting", stream=self.name)
        while not self._inbox.closed:
            try:
                reader, writer = await asyncio.open_connection(url.host, url.port)
            except OSError:
                await asyncio.sleep(RECONNECT_S)
                continue
            self.reconnects += 1
            log.info("tcp reconnected", stream=self.name, reconnects=self.reconnects)
            self._writer = writer
            self._pump = asyncio.create_task(self._read_peer(reader, writer))
            return

    def write(self, data: bytes) -> None:
        """Queue ``data`` on the connection (dropped while a server has no peer)."""
        if self._inbox.closed:
            raise StreamClosedError(f"{self.name} closed")
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(data)

    async def read(self) -> bytes:
        """The next received chunk."""
        return await self._inbox.get()

    def close(self) -> None:
        """Close the connection (and the server); reads raise StreamClosedError."""
        self._inbox.end()
        if self._pump is not None:
            self._pump.cancel()
        if self._writer is not None:
            self._writer.close()
        if self._server is not None:
            self._server.close()


class SerialStream:
    """A serial port read and written through the loop's reader/writer callbacks."""

    def __init__(self, device: str, baud: int) -> None:
        self.name = device
        self._inbox = _Inbox(device)
        self._serial = serial.Serial(device, baud, timeout=0, write_timeout=0)
        self._fd: int = self._serial.fileno()
        os.set_blocking(self._fd, False)
        self._pending = bytearray()
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._fd, self._on_readable)

    @property
    def local_address(self) -> None:
        """Serial ports have no network address."""
        return None

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, _READ_CHUNK)
        except BlockingIOError:
            return
        except OSError as exc:
            log.warning("serial port lost", port=self.name, error=str(exc))
            self.close()
            return
        if not data:  # hang-up
            self.close()
            return
        self._inbox.put(data)

    def _flush(self) -> None:
        try:
            sent = os.write(self._fd, self._pending)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            log.warning("serial write failed", port=self.name, error=str(exc))
            self.close()
            return
        del self._pending[:sent]
        if self._pending:
            self._loop.add_writer(self._fd, self._flush)
        else:
            self._loop.remove_writer(self._fd)

    def write(self, data: bytes) -> None:
        """Queue ``data``; what the port cannot take now is sent when it becomes writable."""
        if self._inbox.closed:
            raise StreamClosedError(f"{self.name} closed")
        self._pending.extend(data)
        self._flush()

    async def read(self) -> bytes:
        """The next received chunk."""
        return await self._inbox.get()

    def close(self) -> None:
        """Close the port; reads raise StreamClosedError."""
        if self._inbox.closed:
            return
        self._inbox.end()
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        with contextlib.suppress(OSError):
            self._serial.close()


NetStream = UdpStream | TcpStream | SerialStream


async def open_stream(url: str, baud: int = 115200) -> NetStream:
    """Open the byte stream ``url`` names (forms in the module doc); ``baud`` for bare devices.

    Raises ValueError for a malformed URL and OSError when the socket or port cannot be opened.
    """
    parsed = parse_url(url, baud)
    if parsed.kind in ("udpin", "udpout"):
        return await UdpStream.open(parsed, url)
    if parsed.kind in ("tcp", "tcpin"):
        return await TcpStream.open(parsed, url)
    try:
        return SerialStream(parsed.device, parsed.baud)
    except serial.SerialException as exc:
        raise OSError(f"serial port {parsed.device}: {exc}") from exc
