"""The vehicle's ground-station links: UDP and TCP endpoints speaking MAVLink 2.

Each link is one endpoint given as a pymavlink-style connection string:

- ``udpout:HOST:PORT``: sends to HOST:PORT from its own socket (an ephemeral
  port) and reads the replies arriving there, as PX4 SITL does toward 14550 and
  14540 + N: QGroundControl and MAVSDK learn the vehicle's address from its
  packets and answer to it.
- ``udpin:HOST:PORT`` (also ``udp:``, pymavlink's default direction): listens on
  HOST:PORT and sends to every peer it has heard from.
- ``tcpin:HOST:PORT``: listens for TCP clients (any number) and serves each.
- ``tcp:HOST:PORT``: connects to a TCP server, and reconnects every second
  while it is away.

Every link has its own ``MAVLink`` encoder, so its sequence numbers count its
own packets (ground stations measure loss per link from them). Reading is
non-blocking and driven by the application's selector. A datagram (or stream
bytes) that is not valid MAVLink is dropped and counted in ``stats.malformed``;
a UDP datagram is parsed on its own, so a cut frame cannot spoil the next one.

MAVLink 2 signing (``autopilot.mavlink.signing``) sits here too, once
``LinkSet.enable_signing`` is called: with a key every frame sent is signed (link id =
the link's index), every message read is checked before the application sees it, and
SETUP_SIGNING is handled here and never reaches the application.
"""

from __future__ import annotations

import errno
import logging
import math
import select
import selectors
import socket
import time
from dataclasses import dataclass
from typing import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.poller import Watcher
from autopilot.mavlink.signing import Signing, Verdict, setup_target_ok, statustext
from quadcore.wire.ports import API_BASE_PORT, GCS_PORT
from quadcore.wire.fastmav import IFLAG_SIGNED, MAGIC_V2, pack, resequence

log = logging.getLogger(__name__)

MAX_UDP_PEERS = 16
"""A udpin link keeps sending to the most recent peers it heard from, at most this many."""
TCP_OUTBUF_LIMIT = 1 << 20
"""A TCP client that lets this many bytes pile up unsent is dropped (it stopped reading)."""
TCP_RECONNECT_S = 1.0
"""A ``tcp:`` link retries its connection this often (wall clock)."""
READ_BURST = 64
"""Datagrams read from one socket per readiness event, so one busy peer cannot stall the loop."""



_SCHEMES = ("udpout", "udpin", "udp", "tcpin", "tcp")
_FORMS = "udpout:HOST:PORT, udpin:HOST:PORT, udp:HOST:PORT, tcpin:HOST:PORT or tcp:HOST:PORT"


@dataclass
class LinkStats:
    """Traffic counters of one link."""

    received: int = 0
    """Valid MAVLink messages received."""
    malformed: int = 0
    """Datagrams or byte runs dropped as not valid MAVLink (bad prefix, CRC, length, unknown id)."""
    sent: int = 0
    """Packets sent (to each peer counted once)."""
    send_errors: int = 0
    """Packets the operating system refused, or dropped for a client that stopped reading."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    scheme: str
    """One of udpout, udpin, tcpin, tcp (``udp`` is normalised to udpin)."""
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse ``SCHEME:HOST:PORT`` (``SCHEME://HOST:PORT`` also accepted); ValueError says what is wrong."""
    raw = text.strip()
    scheme, sep, rest = raw.partition(":")
    if not sep or scheme.lower() not in _SCHEMES:
        raise ValueError(f"link {text!r}: expected {_FORMS}")
    scheme = scheme.lower()
    if rest.startswith("//"):
        rest = rest[2:]
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"link {text!r}: expected {_FORMS}")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"link {text!r}: port {port_text!r} is not a number") from None
    scheme = "udpin" if scheme == "udp" else scheme
    listening = scheme in ("udpin", "tcpin")
    if not (0 if listening else 1) <= port <= 65535:  # a listener on port 0 gets a free port from the OS
        raise ValueError(f"link {text!r}: port {port} outside {'0' if listening else '1'}..65535")
    return Endpoint(scheme, host, port)


def default_endpoints(instance: int) -> list[Endpoint]:
    """The default links of instance N: the ground-station port 14550 and the API port 14540 + N."""
    return [Endpoint("udpout", "127.0.0.1", GCS_PORT), Endpoint("udpout", "127.0.0.1", API_BASE_PORT + instance)]


def trusted_endpoints(instance: int, endpoints: Iterable[Endpoint], names: Iterable[str] = ()) -> frozenset[Endpoint]:
    """The links on which SETUP_SIGNING is accepted: the loopback API link, plus those ``names`` names.

    By default that is every opened endpoint on 127.x.x.x (or ``localhost``) at port 14540 + N,
    the API link that pymavlink scripts and MAVSDK use (opened by default or with ``--out``).
    A name is a connection string as ``--out`` takes it (``udpin:127.0.0.1:14600``), or ``api`` /
    ``gcs`` for the default links; ValueError if it names no opened link.
    """
    opened = list(endpoints)
    api_port = API_BASE_PORT + instance
    trusted = {ep for ep in opened if ep.port == api_port and (ep.host.startswith("127.") or ep.host == "localhost")}
    defaults = default_endpoints(instance)
    for name in names:
        alias = {"gcs": defaults[0], "api": defaults[1]}.get(name.strip().lower())
        ep = alias if alias is not None else parse_endpoint(name)
        if ep not in opened:
            raise ValueError(f"--signing-trusted-link {name}: no such link is open (links: "
                             f"{', '.join(map(str, opened)) or 'none'})")  # fmt: skip
        trusted.add(ep)
    return frozenset(trusted)


def _resolve(ep: Endpoint) -> tuple[str, int]:
    try:
        info = socket.getaddrinfo(ep.host, ep.port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise OSError(f"link {ep}: cannot resolve host {ep.host!r} ({exc})") from None
    return info[0][4][0], ep.port


class _Parser:
    """A MAVLink parser for one byte source; counts what it drops."""

    def __init__(self, stats: LinkStats) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True  # bad bytes come back as BAD_DATA instead of raising
        self._stats = stats

    def feed(self, data: bytes, datagram: bool) -> list:
        """The valid messages in ``data``; a datagram's leftover partial frame is dropped."""
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink can raise from a field it cannot convert
            self._stats.malformed += 1
            self._reset()
            return []
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self._stats.malformed += 1
            else:
                out.append(m)
        if datagram and mav.buf_len() > 0:
            self._stats.malformed += 1
            self._reset()
        self._stats.received += len(out)
        return out

    def _reset(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2


class Link:
    """One ground-station endpoint with its own encoder (sysid, compid, sequence numbers)."""

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int) -> None:
        self.endpoint = endpoint
        self.name = str(endpoint)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.stats = LinkStats()
        self.last_gcs_heartbeat: float | None = None
        """Wall-clock (time.monotonic) time of the last HEARTBEAT of type GCS on this link."""
        self.gcs_systems: dict[int, float] = {}
        """System id of each ground station heard on this link -> time of its last HEARTBEAT."""
        self.signing: Signing | None = None
        """The vehicle's signing state, shared by all links (set by ``LinkSet.enable_signing``)."""
        self.link_id = 0
        """This link's id in the signature block (its index in the LinkSet)."""
        self.trusted = False
        """SETUP_SIGNING is accepted on this link."""

    # what the application calls

    def sockets(self) -> list[socket.socket]:
        """The sockets to watch for reading right now."""
        raise NotImplementedError

    def read(self, sock: socket.socket) -> list:
        """Messages from ``sock`` (readable), without blocking."""
        raise NotImplementedError

    def send(self, msg) -> None:
        """Pack ``msg`` with this link's encoder (its next sequence number) and send it."""
        buf = pack(msg, self.mav)
        signing = self.signing
        if signing is not None and signing.active and buf[0] == MAGIC_V2:
            buf = signing.sign(buf, self.mav.seq, bytes((msg.crc_extra,)), self.link_id)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.write(buf)

    def write(self, buf: bytes) -> None:
        """Send already framed bytes."""
        raise NotImplementedError

    def tick(self, now: float) -> None:
        """Wall-clock duties (TCP reconnection)."""

    def close(self) -> None:
        """Close every socket of the link."""

    def note_heartbeat(self, msg, now: float) -> None:
        """Bookkeeping of a received HEARTBEAT (ground-station presence on this link)."""
        if msg.type == mavlink.MAV_TYPE_GCS:
            self.last_gcs_heartbeat = now
            self.gcs_systems[msg.get_srcSystem()] = now

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}>"


class UdpLink(Link):
    """``udpout`` (fixed destination, replies read on the same socket) or ``udpin`` (listen, learn peers)."""

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int) -> None:
        super().__init__(endpoint, sysid, compid)
        addr = _resolve(endpoint)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._listen = endpoint.scheme == "udpin"
        self._peers: dict[tuple[str, int], float] = {}
        if self._listen:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                self._sock.bind(addr)
            except OSError as exc:
                self._sock.close()
                raise OSError(f"link {endpoint}: cannot listen on {addr[0]}:{addr[1]} ({exc.strerror or exc})") from None
        else:
            self._dest = addr
            # Bound now (not at the first send) so the source port, which ground stations answer to, is fixed.
            self._sock.bind(("127.0.0.1" if addr[0].startswith("127.") else "0.0.0.0", 0))
        self._parser = _Parser(self.stats)

    @property
    def local_address(self) -> tuple[str, int]:
        """The socket's own (host, port)."""
        return self._sock.getsockname()

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Where the link sends: its destination (udpout) or the peers heard from (udpin)."""
        return list(self._peers) if self._listen else [self._dest]

    def sockets(self) -> list[socket.socket]:
        return [self._sock]

    def read(self, sock: socket.socket) -> list:
        out: list = []
        for _ in range(READ_BURST):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from an earlier send: nobody listens there yet
                continue
            if self._listen:
                self._learn(addr)
            out.extend(self._parser.feed(data, datagram=True))
        return out

    def _learn(self, addr: tuple[str, int]) -> None:
        peers = self._peers
        peers.pop(addr, None)
        peers[addr] = time.monotonic()
        while len(peers) > MAX_UDP_PEERS:
            del peers[next(iter(peers))]  # the longest silent

    def write(self, buf: bytes) -> None:
        targets = self._peers if self._listen else (self._dest,)
        for addr in targets:
            try:
                self._sock.sendto(buf, addr)
                self.stats.sent += 1
            except OSError:
                self.stats.send_errors += 1

    def close(self) -> None:
        self._sock.close()


class _TcpConn:
    """One TCP stream: its socket, its parser, its unsent bytes."""

    def __init__(self, sock: socket.socket, stats: LinkStats) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self.parser = _Parser(stats)
        self.out = bytearray()
        self.alive = True

    def read(self) -> list:
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            self.alive = False
            return []
        if not data:  # orderly close by the peer
            self.alive = False
            return []
        return self.parser.feed(data, datagram=False)

    def write(self, buf: bytes, stats: LinkStats) -> None:
        # Whole frames only: a frame that does not fit waits in ``out``, so the stream stays framed.
        self.out += buf
        try:
            n = self.sock.send(self.out)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self.alive = False
            stats.send_errors += 1
            return
        del self.out[:n]
        stats.sent += 1
        if len(self.out) > TCP_OUTBUF_LIMIT:
            log.warning("TCP client %s stopped reading; dropping it", _peer_name(self.sock))
            stats.send_errors += 1
            self.alive = False

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


def _peer_name(sock: socket.socket) -> str:
    try:
        host, port = sock.getpeername()[:2]
        return f"{host}:{port}"
    except OSError:
        return "?"


class TcpServerLink(Link):
    """``tcpin``: accepts any number of TCP clients; every client gets all telemetry."""

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int) -> None:
        super().__init__(endpoint, sysid, compid)
        addr = _resolve(endpoint)
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listen.bind(addr)
            self._listen.listen(8)
        except OSError as exc:
            self._listen.close()
            raise OSError(f"link {endpoint}: cannot listen on {addr[0]}:{addr[1]} ({exc.strerror or exc})") from None
        self._listen.setblocking(False)
        self._conns: dict[socket.socket, _TcpConn] = {}

    @property
    def local_address(self) -> tuple[str, int]:
        return self._listen.getsockname()

    @property
    def clients(self) -> int:
        """Number of connected clients."""
        return len(self._conns)

    def sockets(self) -> list[socket.socket]:
        return [self._listen, *self._conns]

    def read(self, sock: socket.socket) -> list:
        if sock is self._listen:
            try:
                client, _ = self._listen.accept()
            except OSError:
                return []
            self._conns[client] = _TcpConn(client, self.stats)
            return []
        conn = self._conns.get(sock)
        if conn is None:
            return []
        msgs = conn.read()
        if not conn.alive:
            self._drop(conn)
        return msgs

    def write(self, buf: bytes) -> None:
        for conn in list(self._conns.values()):
            conn.write(buf, self.stats)
            if not conn.alive:
                self._drop(conn)

    def _drop(self, conn: _TcpConn) -> None:
        self._conns.pop(conn.sock, None)
        conn.close()

    def close(self) -> None:
        for conn in list(self._conns.values()):
            conn.close()
        self._conns.clear()
        self._listen.close()


class TcpClientLink(Link):
    """``tcp``: connects to a TCP server (non-blocking) and reconnects while it is away."""

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int) -> None:
        super().__init__(endpoint, sysid, compid)
        self._addr = _resolve(endpoint)
        self._conn: _TcpConn | None = None
        self._connecting: socket.socket | None = None
        self._next_try = -math.inf
        self.tick(time.monotonic())

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def sockets(self) -> list[socket.socket]:
        return [self._conn.sock] if self._conn is not None else []

    def read(self, sock: socket.socket) -> list:
        conn = self._conn
        if conn is None or sock is not conn.sock:
            return []
        msgs = conn.read()
        if not conn.alive:
            self._lost()
        return msgs

    def write(self, buf: bytes) -> None:
        conn = self._conn
        if conn is None:
            return
        conn.write(buf, self.stats)
        if not conn.alive:
            self._lost()

    def tick(self, now: float) -> None:
        if self._conn is not None:
            return
        if self._connecting is not None:
            self._check_connect()
            return
        if now < self._next_try:
            return
        self._next_try = now + TCP_RECONNECT_S
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        err = sock.connect_ex(self._addr)
        if err in (0, errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
            self._connecting = sock
            self._check_connect()
        else:
            sock.close()

    def _check_connect(self) -> None:
        sock = self._connecting
        assert sock is not None
        _, writable, _ = select.select([], [sock], [], 0)
        if not writable:
            return
        self._connecting = None
        if sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) != 0:
            sock.close()
            return
        self._conn = _TcpConn(sock, self.stats)
        log.info("link %s connected", self.name)

    def _lost(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
            log.info("link %s lost; reconnecting", self.name)

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._connecting is not None:
            self._connecting.close()
            self._connecting = None


def open_link(endpoint: Endpoint | str, sysid: int, compid: int = 1) -> Link:
    """Open one link; ValueError for a bad connection string, OSError if the socket cannot be opened."""
    ep = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
    if ep.scheme in ("udpout", "udpin"):
        return UdpLink(ep, sysid, compid)
    if ep.scheme == "tcpin":
        return TcpServerLink(ep, sysid, compid)
    return TcpClientLink(ep, sysid, compid)


MAX_DATAGRAM = 1400
"""Largest datagram of held frames, bytes: a 1500-byte Ethernet MTU less the IP and UDP headers, with room
to spare, so that a link to a ground station on another machine is not fragmented."""


class LinkSet:
    """All ground-station links of the vehicle, registered with the application's selector."""

    def __init__(self, links: Iterable[Link], selector: Watcher) -> None:
        self.links = list(links)
        self._selector = selector
        self._registered: dict[socket.socket, Link] = {}
        self._held: list[tuple[Link, bytes]] | None = None
        self.signing: Signing | None = None
        """MAVLink 2 signing of every link; None until ``enable_signing`` (then nothing is signed or checked)."""
        for i, link in enumerate(self.links):
            link.link_id = i & 0xFF
        self.sync()

    def enable_signing(self, signing: Signing, trusted: Iterable[Endpoint]) -> None:
        """Sign and check on every link with ``signing``; SETUP_SIGNING is accepted on the ``trusted`` endpoints.

        ``signing`` may be inactive (no key yet, or ``--no-signing``): SETUP_SIGNING is still
        handled here (accepted on a trusted link, answered with a STATUSTEXT), never passed on.
        """
        trusted = set(trusted)
        self.signing = signing
        for link in self.links:
            link.signing = signing
            link.trusted = link.endpoint in trusted

    def sync(self) -> None:
        """Make the selector watch exactly the links' current sockets (TCP clients come and go)."""
        want: dict[socket.socket, Link] = {}
        for link in self.links:
            for sock in link.sockets():
                want[sock] = link
        for sock in list(self._registered):
            if sock not in want:
                try:
                    self._selector.unregister(sock)
                except (KeyError, ValueError):  # already closed
                    pass
                del self._registered[sock]
        for sock, link in want.items():
            if sock not in self._registered:
                self._selector.register(sock, selectors.EVENT_READ, link)
                self._registered[sock] = link

    def read(self, sock: socket.socket, link: Link) -> list:
        """Messages from a readable socket of ``link``; keeps the selector in step with TCP clients.

        With signing enabled, only the messages the signing rules accept come back, and
        SETUP_SIGNING is handled here.
        """
        if isinstance(link, UdpLink):  # one fixed socket
            msgs = link.read(sock)
        else:
            before = len(link.sockets())
            msgs = link.read(sock)
            if len(link.sockets()) != before:
                self.sync()
        if self.signing is None or not msgs:
            return msgs
        return self._signing_filter(msgs, link, self.signing)

    def _signing_filter(self, msgs: list, link: Link, signing: Signing) -> list:
        out = []
        for msg in msgs:
            if signing.active:
                verdict = signing.check(msg, link.trusted)
                if not verdict.accepted:
                    if signing.first_refusal(link.name, msg, verdict):
                        log.warning("signing: refused %s %s from %d/%d on link %s (further ones are only counted)",
                                    verdict.value, msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(),
                                    link.name)  # fmt: skip
                    continue
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING:
                self._setup_signing(msg, link, signing)
                continue
            out.append(msg)
        return out

    def _setup_signing(self, msg, link: Link, signing: Signing) -> None:
        if not setup_target_ok(msg, signing.sysid, signing.compid):
            return  # another vehicle's key is none of our business (and must not be echoed)
        accepted, text = signing.setup(msg, link.trusted)
        # The secret key itself is never logged (the spec: keep it out of logs).
        log.warning("signing: SETUP_SIGNING from %d/%d on link %s %s: %s", msg.get_srcSystem(),
                    msg.get_srcComponent(), link.name, "accepted" if accepted else "refused", text)  # fmt: skip
        link.send(statustext(text, mavlink.MAV_SEVERITY_NOTICE if accepted else mavlink.MAV_SEVERITY_WARNING))

    def broadcast(self, msg) -> None:
        """Send ``msg`` on every link, each with its own sequence number.

        The message is packed once; the other links get a copy with their sequence number and
        its CRC patched in (~1 us instead of pymavlink's ~5 us pack per link).
        """
        links = self.links
        if not links:
            return
        signing = self.signing
        if signing is not None and signing.active:
            self._broadcast_signed(msg, signing)
            return
        first = links[0]
        buf = pack(msg, first.mav)
        first.mav.seq = (first.mav.seq + 1) & 0xFF
        self._write(first, buf)
        if len(links) == 1:
            return
        extra = getattr(msg, "crc_extra", None)
        if buf[0] != MAGIC_V2 or buf[2] & IFLAG_SIGNED or extra is None:
            for link in links[1:]:
                link.send(msg)
            return
        frame = bytearray(buf)
        extra_byte = bytes((extra,))
        for link in links[1:]:
            mav = link.mav
            resequence(frame, mav.seq, extra_byte)
            mav.seq = (mav.seq + 1) & 0xFF
            self._write(link, bytes(frame))

    def hold(self) -> None:
        """Keep what is broadcast from now on until ``release``: then each link sends it in as few datagrams as fit.

        A control step's telemetry (several streams fall due on the same step) goes out as one
        datagram per link, as PX4 buffers its streams per UDP packet: one send system call and one
        wake-up of each ground station per step instead of one per message. MAVLink frames carry
        their own length, so every client parses a datagram of several frames.
        """
        self._held = []

    def release(self) -> None:
        """Send what was held since ``hold``, in order, per link in datagrams of at most MAX_DATAGRAM bytes."""
        held, self._held = self._held, None
        if not held:
            return
        per_link: dict[Link, list[bytes]] = {}
        for link, buf in held:
            per_link.setdefault(link, []).append(buf)
        for link, frames in per_link.items():
            chunk: list[bytes] = []
            size = 0
            for frame in frames:
                if chunk and size + len(frame) > MAX_DATAGRAM:
                    link.write(b"".join(chunk))
                    chunk, size = [], 0
                chunk.append(frame)
                size += len(frame)
            link.write(chunk[0] if len(chunk) == 1 else b"".join(chunk))

    def _write(self, link: Link, buf: bytes) -> None:
        if self._held is None:
            link.write(buf)
        else:
            self._held.append((link, buf))

    def _broadcast_signed(self, msg, signing: Signing) -> None:
        # A signature covers the header, sequence number included, so a signed frame cannot be
        # re-sequenced: the message is packed once unsigned and each link's copy signed on its own
        # (its sequence number, link id and timestamp), which is also what patching the seq would cost.
        links = self.links
        buf = pack(msg, links[0].mav)
        if buf[0] != MAGIC_V2:  # pragma: no cover - the v20 dialect always frames MAVLink 2
            for link in links:
                link.send(msg)
            return
        extra = bytes((msg.crc_extra,))
        for link in links:
            mav = link.mav
            self._write(link, signing.sign(buf, mav.seq, extra, link.link_id))
            mav.seq = (mav.seq + 1) & 0xFF

    def tick(self, now: float) -> None:
        """Wall-clock duties of every link (and of signing: the persisted timestamp reserve)."""
        if self.signing is not None:
            self.signing.tick()
        changed = False
        for link in self.links:
            before = len(link.sockets())
            link.tick(now)
            changed |= len(link.sockets()) != before
        if changed:
            self.sync()

    def close(self) -> None:
        for sock in list(self._registered):
            try:
                self._selector.unregister(sock)
            except (KeyError, ValueError):
                pass
        self._registered.clear()
        for link in self.links:
            link.close()
        if self.signing is not None:
            self.signing.close()
            self.signing = None

    @property
    def malformed(self) -> int:
        """Malformed packets dropped on all links."""
        return sum(link.stats.malformed for link in self.links)


def open_links(endpoints: Iterable[Endpoint], sysid: int, compid: int = 1,
               opener: Callable[[Endpoint, int, int], Link] = open_link) -> list[Link]:  # fmt: skip
    """Open every endpoint; on a failure the ones already open are closed before the OSError propagates."""
    links: list[Link] = []
    try:
        for ep in endpoints:
            links.append(opener(ep, sysid, compid))
    except BaseException:
        for link in links:
            link.close()
        raise
    return links
