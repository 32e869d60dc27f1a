"""MAVLink 2 message signing (autopilot.mavlink.signing, wired into autopilot.mavlink.links).

Unit tests check the framing bit for bit against pymavlink's own signer, the acceptance rules
(unsigned, wrong key, replayed, stale, RADIO_STATUS, SETUP_SIGNING on trusted and untrusted links),
the key file (0600, atomic, survives a restart, the timestamp never reused) and the LinkSet on
real loopback sockets.

Process tests start the real SITL and autopilot (``python -m sitl`` / ``python -m autopilot``,
instance K >= 200 with free ports) with two links: the loopback API link udpout
127.0.0.1:14540+K (trusted by default) and an untrusted ``udpin`` link, and talk to them with
pymavlink (``setup_signing``) and MAVProxy (``signing setup``). The counters are read from the
autopilot's exit summary. Every process started is stopped in ``finally``.
"""

from __future__ import annotations

import hashlib
import os
import re
import selectors
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.links import LinkSet, open_link, parse_endpoint, trusted_endpoints
from autopilot.mavlink.signing import (
    RESERVE_TICKS,
    SIGNING_FILE,
    STALE_TICKS,
    Signing,
    SigningKeyStore,
    Verdict,
    frame_timestamp,
    sign_frame,
    wall_ticks,
)
from autopilot.storage import StateDir
from tests.test_clients import MavProxy
from quadsim.launcher import reserve_instance

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
KEY = hashlib.sha256(b"correct horse").digest()
OTHER_KEY = hashlib.sha256(b"battery staple").digest()
NOW = 1_765_000_000.0  # a fixed Unix time (Dec 2025) for the unit tests' clocks


class Clock:
    """A settable Unix clock."""

    def __init__(self, t: float = NOW) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _encoder(sysid=250, compid=190, key: bytes | None = None, link_id=0, timestamp: int | None = None):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.timestamp = wall_ticks(NOW) if timestamp is None else timestamp
        mav.signing.sign_outgoing = True
    return mav


def _parse(frame: bytes):
    (msg,) = mavlink.MAVLink(None).parse_buffer(frame)
    return msg


def _command(mav, command=mavlink.MAV_CMD_REQUEST_MESSAGE, p1=148.0, target=1) -> bytes:
    return mavlink.MAVLink_command_long_message(target, 1, command, 0, p1, 0, 0, 0, 0, 0, 0).pack(mav)


def _setup_msg(key: bytes, ts: int, target=1):
    return _parse(mavlink.MAVLink_setup_signing_message(target, 1, list(key), ts).pack(_encoder()))


# ============================================================================ unit: framing


def test_signed_frames_are_pymavlinks_bit_for_bit_and_verify():
    for link_id, ts, msg in ((0, 1, mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)),
                             (7, 2**47 + 12345, mavlink.MAVLink_statustext_message(6, b"hello", 0, 0)),
                             (255, wall_ticks(NOW),
                              mavlink.MAVLink_param_value_message(b"MIS_TAKEOFF_ALT", 2.5, 9, 200, 3))):  # fmt: skip
        ref = _encoder(3, 1, KEY, link_id, ts)
        ref.seq = 41
        expected = msg.pack(ref)
        plain = _encoder(3, 1)
        got = sign_frame(msg.pack(plain), 41, bytes((msg.crc_extra,)), link_id, ts, KEY)
        assert got == expected
        assert frame_timestamp(got) == ts
        rx = mavlink.MAVLink(None)
        rx.signing.secret_key = KEY
        assert len(rx.parse_buffer(got)) == 1 and rx.signing.goodsig_count == 1
    assert wall_ticks(1420070400.0 + 1.5) == 150_000 and wall_ticks(0.0) == 0


# ============================================================================ unit: acceptance rules


def _signing(key: bytes | None = KEY, clock=None) -> Signing:
    s = Signing(None, 1, 1, clock=clock or Clock())
    if key is not None:
        accepted, text = s.setup(_setup_msg(key, wall_ticks(NOW)), trusted=True)
        assert accepted and text == "Signing: on"
    return s


def test_verdicts_signed_unsigned_wrong_key_replayed_stale_and_allowed():
    s = _signing()
    gcs = _encoder(key=KEY, link_id=3)
    first = _command(gcs)
    assert s.check(_parse(first), trusted=False) is Verdict.SIGNED
    assert s.check(_parse(_command(gcs)), trusted=False) is Verdict.SIGNED  # next timestamp
    assert s.check(_parse(first), trusted=False) is Verdict.REPLAYED  # the captured frame again
    assert s.check(_parse(_command(_encoder())), trusted=True) is Verdict.UNSIGNED  # trusted: still refused
    assert s.check(_parse(_command(_encoder(key=OTHER_KEY))), trusted=False) is Verdict.BAD_SIGNATURE
    # another stream (link id 4), a minute and a tick behind the vehicle: stale; 59 s behind: fine
    assert s.check(_parse(_command(_encoder(key=KEY, link_id=4, timestamp=s.timestamp - STALE_TICKS - 1))),
                   trusted=False) is Verdict.STALE  # fmt: skip
    assert s.check(_parse(_command(_encoder(key=KEY, link_id=4, timestamp=s.timestamp - 59 * 100_000))),
                   trusted=False) is Verdict.SIGNED  # fmt: skip
    # RADIO_STATUS always passes; SETUP_SIGNING unsigned only on a trusted link
    radio = _parse(mavlink.MAVLink_radio_status_message(200, 190, 50, 40, 30, 0, 0).pack(_encoder()))
    assert s.check(radio, trusted=False) is Verdict.ALLOWED_UNSIGNED
    setup = _setup_msg(OTHER_KEY, 0)
    assert s.check(setup, trusted=True) is Verdict.ALLOWED_UNSIGNED
    assert s.check(setup, trusted=False) is Verdict.UNSIGNED
    v = s.stats.verdicts
    assert (v[Verdict.SIGNED], v[Verdict.REPLAYED], v[Verdict.UNSIGNED], v[Verdict.BAD_SIGNATURE], v[Verdict.STALE],
            v[Verdict.ALLOWED_UNSIGNED]) == (3, 1, 2, 1, 1, 2)  # fmt: skip
    assert s.stats.rejected == 5


def test_forged_frame_does_not_move_the_stream_and_newer_timestamps_are_adopted():
    s = _signing()
    ahead = wall_ticks(NOW) + 10 * 100_000
    forged = _command(_encoder(key=OTHER_KEY, link_id=1, timestamp=ahead + 1000))
    assert s.check(_parse(forged), trusted=False) is Verdict.BAD_SIGNATURE
    # pymavlink's own check would have set the stream to ahead + 1000 first and refused this one
    assert s.check(_parse(_command(_encoder(key=KEY, link_id=1, timestamp=ahead))), trusted=False) is Verdict.SIGNED
    assert s.timestamp == ahead  # the spec: a newer timestamp from a correctly signed message is adopted
    assert s.next_timestamp() == ahead + 1


def test_setup_rules_untrusted_zero_key_and_no_signing():
    s = _signing(key=None)
    assert not s.active
    assert s.setup(_setup_msg(KEY, 0), trusted=False) == (False, "Signing: SETUP_SIGNING refused on this link")
    assert not s.active
    assert s.setup(_setup_msg(bytes(32), 5), trusted=True)[0] is False  # a zero key with a timestamp: not a key
    assert s.setup(_setup_msg(KEY, 0), trusted=True) == (True, "Signing: on") and s.active
    assert s.setup(_setup_msg(bytes(32), 0), trusted=True) == (True, "Signing: off, key removed") and not s.active
    off = Signing(None, 1, 1, enabled=False, clock=Clock())
    assert off.setup(_setup_msg(KEY, 0), trusted=True) == (False, "Signing: off for this run (--no-signing)")
    assert (s.stats.setup_accepted, s.stats.setup_refused) == (2, 2)


# ============================================================================ unit: the key file


def test_key_file_mode_restart_and_timestamps_never_reused(tmp_path):
    state = StateDir(tmp_path / "state")
    clock = Clock()
    s = Signing(SigningKeyStore(state), 1, 1, clock=clock)
    assert not s.active and not state.file(SIGNING_FILE).exists()
    assert s.setup(_setup_msg(KEY, 0), trusted=True)[0]
    path = state.file(SIGNING_FILE)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    doc = state.load_json(SIGNING_FILE, None)
    assert bytes.fromhex(doc["secret_key"]) == KEY and doc["timestamp"] == wall_ticks(NOW) + RESERVE_TICKS
    sent = [s.next_timestamp() for _ in range(1000)]
    assert sent == sorted(set(sent)) and sent[0] > wall_ticks(NOW)

    # A crash (no close) with the clock set back an hour: the restart starts at the reserve.
    clock.t = NOW - 3600
    crashed = Signing(SigningKeyStore(state), 1, 1, clock=clock)
    assert crashed.active and crashed.next_timestamp() > max(sent)
    # the restart stored a reserve 30 s past its start (the old reserve, NOW + 30 s); tick() moves
    # it on only once half of it is used up
    clock.t = NOW + 40.0
    before = state.load_json(SIGNING_FILE, None)["timestamp"]
    crashed.tick()
    assert state.load_json(SIGNING_FILE, None)["timestamp"] == before == wall_ticks(NOW) + 2 * RESERVE_TICKS
    clock.t = NOW + 46.0
    before = state.load_json(SIGNING_FILE, None)["timestamp"]
    crashed.tick()
    after = state.load_json(SIGNING_FILE, None)["timestamp"]
    assert after > before and after == wall_ticks(clock.t) + RESERVE_TICKS
    last = crashed.next_timestamp()
    crashed.close()  # a clean stop stores the last timestamp sent + 1
    assert state.load_json(SIGNING_FILE, None)["timestamp"] == last + 1
    clean = Signing(SigningKeyStore(state), 1, 1, clock=clock)
    assert clean.next_timestamp() > last

    # --no-signing ignores the key and leaves the file alone; the zero key deletes it
    off = Signing(SigningKeyStore(state), 1, 1, enabled=False, clock=clock)
    assert not off.active and path.exists()
    assert clean.setup(_setup_msg(bytes(32), 0), trusted=True)[0] and not path.exists()
    assert not Signing(SigningKeyStore(state), 1, 1, clock=clock).active


def test_unusable_key_file_is_set_aside_and_signing_is_off(tmp_path, caplog):
    state = StateDir(tmp_path)
    state.save_json(SIGNING_FILE, {"secret_key": "abcd", "timestamp": 1})
    assert not Signing(SigningKeyStore(state), 1, 1).active
    assert "unusable" in caplog.text
    state.file(SIGNING_FILE).write_text("{not json")
    assert not Signing(SigningKeyStore(state), 1, 1).active
    assert state.file(SIGNING_FILE + ".corrupt").exists()


def test_trusted_endpoints_default_aliases_and_errors():
    eps = [parse_endpoint(t) for t in ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14543", "udpin:0.0.0.0:14600",
                                       "tcpin:127.0.0.1:5760")]  # fmt: skip
    assert trusted_endpoints(3, eps) == {eps[1]}
    assert trusted_endpoints(0, eps) == set()  # instance 0's API port 14540 is not open here
    assert trusted_endpoints(3, eps, ["gcs", "udp:0.0.0.0:14600", "TCPIN://127.0.0.1:5760"]) == set(eps)
    with pytest.raises(ValueError, match="no such link is open"):
        trusted_endpoints(3, eps, ["udpin:127.0.0.1:9"])
    with pytest.raises(ValueError, match="expected"):
        trusted_endpoints(3, eps, ["bogus"])


# ============================================================================ unit: LinkSet on sockets


def _udp_peer() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def _read_all(links: LinkSet, sel, timeout=0.5) -> list:
    out = []
    for key, _ in sel.select(timeout):
        if key.data is not None:
            out.extend(links.read(key.fileobj, key.data))
    return out


def test_linkset_signs_each_link_checks_incoming_and_handles_setup(tmp_path):
    peers = [_udp_peer(), _udp_peer()]
    sel = selectors.DefaultSelector()
    links = LinkSet([open_link(f"udpout:127.0.0.1:{p.getsockname()[1]}", 1) for p in peers], sel)
    signing = Signing(SigningKeyStore(StateDir(tmp_path)), 1, 1)
    links.enable_signing(signing, {links.links[0].endpoint})
    try:
        # no key yet: unsigned traffic as before; SETUP_SIGNING on the untrusted link 1 is refused
        links.broadcast(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
        assert all(p.recv(300)[2] & 1 == 0 for p in peers)
        vehicle = [link.local_address for link in links.links]
        setup = mavlink.MAVLink_setup_signing_message(1, 1, list(KEY), 0).pack(_encoder())
        peers[1].sendto(setup, vehicle[1])
        assert _read_all(links, sel) == [] and not signing.active
        assert b"refused" in _parse(peers[1].recv(300)).text.encode()
        peers[0].sendto(setup, vehicle[0])
        assert _read_all(links, sel) == [] and signing.active
        assert _parse(peers[0].recv(300)).text == "Signing: on"
        # broadcast: one frame per link, its own sequence number and link id, valid for the key
        links.broadcast(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
        for i, p in enumerate(peers):
            frame = p.recv(300)
            rx = mavlink.MAVLink(None)
            rx.signing.secret_key = KEY
            (msg,) = rx.parse_buffer(frame)
            assert msg.get_type() == "HEARTBEAT" and frame[-13] == i and rx.signing.goodsig_count == 1
            assert frame[4] == links.links[i].mav.seq - 1
        # incoming: the signed command passes, the unsigned and wrongly signed ones do not
        peers[1].sendto(_command(_encoder(key=KEY, timestamp=wall_ticks(time.time()))), vehicle[1])
        peers[1].sendto(_command(_encoder()), vehicle[1])
        peers[1].sendto(_command(_encoder(key=OTHER_KEY)), vehicle[1])
        time.sleep(0.05)
        got = _read_all(links, sel)
        assert [m.get_type() for m in got] == ["COMMAND_LONG"] and got[0].get_msgbuf()[2] & 1
        v = signing.stats.verdicts
        assert (v[Verdict.SIGNED], v[Verdict.UNSIGNED], v[Verdict.BAD_SIGNATURE]) == (1, 1, 1)
    finally:
        links.close()
        sel.close()
        for p in peers:
            p.close()
    assert StateDir(tmp_path).load_json(SIGNING_FILE, None)["timestamp"] == signing.timestamp + 1


def test_signing_cost_per_message():
    """hashlib's SHA-256 over a ~40-byte frame plus the CRC: a few microseconds (target < 10 us)."""
    s = _signing()
    msg = mavlink.MAVLink_attitude_message(1234, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03)
    buf, extra = msg.pack(_encoder(1, 1)), bytes((msg.crc_extra,))
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for i in range(2000):
            s.sign(buf, i & 0xFF, extra, 1)
        best = min(best, (time.perf_counter() - t0) / 2000 * 1e6)
    incoming = _parse(s.sign(buf, 0, extra, 1))  # checked in full each time (signature, then stream)
    t0 = time.perf_counter()
    for _ in range(2000):
        s.check(incoming, trusted=False)
    check_us = (time.perf_counter() - t0) / 2000 * 1e6
    print(f"signing: {best:.2f} us per outgoing frame, {check_us:.2f} us to check an incoming one")
    assert best < 10.0 and check_us < 10.0


# ============================================================================ processes


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_used: set[int] = set()


def _pick_instance() -> int:
    """An instance K in 200..254 whose simulator port 4560+K and API port 14540+K are free."""
    start = (os.getpid() * 11) % 55
    for i in range(55):
        k = 200 + (start + i) % 55
        if k not in _used and _port_free(4560 + k) and _port_free(14540 + k) and reserve_instance(k):
            _used.add(k)
            return k
    pytest.skip("no free instance for the signing process test")


class Proc:
    """A subprocess with its output in a file, stopped by ``stop``."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self._fh = open(log, "ab")
        self.p = subprocess.Popen([PYTHON, *args], cwd=ROOT, stdout=self._fh, stderr=subprocess.STDOUT)

    def stop(self, timeout: float = 15.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._fh.close()
        return self.p.returncode

    def text(self) -> str:
        return self.log.read_text(errors="replace")


class Vehicle:
    """quad-sitl + quad-autopilot (instance K): a trusted API link and an untrusted udpin link."""

    def __init__(self, tmp: Path) -> None:
        self.k = _pick_instance()
        self.sysid = self.k + 1
        self.api_port = 14540 + self.k
        self.untrusted_port = _free_port()
        self.tmp = tmp
        self.state = tmp / "state"
        self.sitl = Proc(["-m", "sitl", "--instance", str(self.k), "--speedup", "1"], tmp / "sitl.log")
        self.ap: Proc | None = None
        self.runs = 0

    def start_autopilot(self, *extra: str) -> None:
        self.runs += 1
        self.ap = Proc(["-m", "autopilot", "--instance", str(self.k), "--no-default-links",
                        "--out", f"udpout:127.0.0.1:{self.api_port}",
                        "--out", f"udpin:127.0.0.1:{self.untrusted_port}",
                        "--state-dir", str(self.state), *extra], self.tmp / f"autopilot{self.runs}.log")  # fmt: skip

    def wait_started(self, timeout: float = 120.0) -> str:
        """The autopilot's signing line, once it printed it (its links are open from then on)."""
        assert self.ap is not None
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = re.search(r"^quad-autopilot: MAVLink 2 signing .*$", self.ap.text(), re.M)
            if m:
                return m.group(0)
            assert self.ap.p.poll() is None, f"autopilot exited\n{self.ap.text()[-3000:]}"
            time.sleep(0.1)
        raise AssertionError(f"autopilot not started after {timeout:g} s\n{self.ap.text()[-3000:]}")

    def stop_autopilot(self) -> str:
        """Stop the autopilot; its output (the exit summary has the signing counters)."""
        assert self.ap is not None
        status = self.ap.stop()
        out = self.ap.text()
        assert status == 0, f"autopilot exit status {status}\n{out[-3000:]}"
        self.ap = None
        return out

    def close(self) -> None:
        if self.ap is not None:
            self.ap.stop()
        self.sitl.stop()


def _counters(output: str) -> dict[str, int]:
    line = next(x for x in output.splitlines() if x.startswith("quad-autopilot: signing: "))
    num = lambda label: int(re.search(r"(\d+) " + label, line).group(1))  # noqa: E731
    return {k: num(k) for k in ("signed accepted", "unsigned allowed", "unsigned,", "bad signature", "replayed",
                                "stale", "accepted,", "refused;", "frames signed")}  # fmt: skip


class Gcs:
    """A pymavlink ground station on one of the vehicle's links."""

    def __init__(self, conn: str, sysid: int) -> None:
        self.conn = mavutil.mavlink_connection(conn, source_system=250, source_component=190)
        self.sysid = sysid
        self.texts: list[str] = []

    def recv(self, timeout: float = 0.5):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is not None and m.get_type() == "STATUSTEXT":
            self.texts.append(m.text)
        return m

    def wait(self, pred, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv()
            if m is not None and m.get_type() != "BAD_DATA" and pred(m):
                return m
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}; texts {self.texts}")

    def heartbeat(self, timeout: float = 60.0):
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.sysid, timeout,
                         "the vehicle's HEARTBEAT")  # fmt: skip

    def send_raw(self, frame: bytes) -> None:
        self.conn.write(frame)

    def command_frame(self, command: int = mavlink.MAV_CMD_REQUEST_MESSAGE, p1: float = 148.0) -> bytes:
        """A COMMAND_LONG framed by this connection's encoder (signed if signing is set up on it)."""
        mav = self.conn.mav
        frame = mavlink.MAVLink_command_long_message(self.sysid, 1, command, 0, p1, 0, 0, 0, 0, 0, 0).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return frame

    def ack_for(self, frame: bytes, command: int = mavlink.MAV_CMD_REQUEST_MESSAGE, timeout: float = 3.0):
        """Send ``frame``; the COMMAND_ACK for ``command`` that follows, or None within ``timeout``."""
        self.drain()
        self.send_raw(frame)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(0.2)
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == command:
                return m
        return None

    def param(self, name: str, timeout: float = 5.0) -> float:
        self.conn.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
        return self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout, name).param_value

    def drain(self) -> None:
        while self.recv(0.05) is not None:
            pass

    def close(self) -> None:
        self.conn.close()


def _signed(m) -> bool:
    return bool(m.get_msgbuf()[2] & 1)


@pytest.mark.timeout(420)
def test_signing_end_to_end_with_pymavlink(tmp_path):
    v = Vehicle(tmp_path)
    api = untrusted = None
    try:
        v.start_autopilot()
        api = Gcs(f"udpin:127.0.0.1:{v.api_port}", v.sysid)
        hb = api.heartbeat(120.0)
        assert not _signed(hb)
        assert api.ack_for(api.command_frame()).result == mavlink.MAV_RESULT_ACCEPTED  # no key: as before
        untrusted = Gcs(f"udpout:127.0.0.1:{v.untrusted_port}", v.sysid)
        untrusted.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        untrusted.heartbeat(10.0)  # the udpin link has learnt this peer

        # 1. SETUP_SIGNING on the untrusted link: refused, signing stays off
        untrusted.conn.mav.setup_signing_send(v.sysid, 1, list(KEY), wall_ticks(time.time()))
        untrusted.wait(lambda m: m.get_type() == "STATUSTEXT" and "refused" in m.text, 5.0, "the refusal")
        assert not _signed(api.heartbeat(5.0))

        # 2. on the API link: accepted; from now on everything the vehicle sends is signed
        api.conn.mav.setup_signing_send(v.sysid, 1, list(KEY), wall_ticks(time.time()))
        api.conn.setup_signing(KEY, sign_outgoing=True, link_id=0)
        text = api.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("Signing"), 5.0, "STATUSTEXT")
        assert text.text == "Signing: on" and _signed(text)
        assert _signed(api.heartbeat(5.0)) and api.conn.mav.signing.goodsig_count > 0
        key_file = v.state / SIGNING_FILE
        assert stat.S_IMODE(key_file.stat().st_mode) == 0o600 and KEY.hex() in key_file.read_text()

        # 3. signed command: ACK, itself signed
        captured = api.command_frame()
        ack = api.ack_for(captured)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and _signed(ack)
        # 4. the same frame again, verbatim: a replay, no ACK
        assert api.ack_for(captured) is None
        # 5. unsigned: no ACK; and an unsigned PARAM_SET changes nothing
        plain = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        unsigned = mavlink.MAVLink_command_long_message(v.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148.0,
                                                        0, 0, 0, 0, 0, 0).pack(plain)  # fmt: skip
        assert api.ack_for(unsigned) is None
        before = api.param("MIS_TAKEOFF_ALT")
        api.send_raw(mavlink.MAVLink_param_set_message(v.sysid, 1, b"MIS_TAKEOFF_ALT", before + 3.0, 9).pack(plain))
        time.sleep(0.5)
        assert api.param("MIS_TAKEOFF_ALT") == pytest.approx(before)
        # 6. wrong key: no ACK
        wrong = _encoder(key=OTHER_KEY, timestamp=wall_ticks(time.time()))
        assert api.ack_for(_command(wrong, target=v.sysid)) is None
        # 7. signed traffic on the untrusted link is fine (only SETUP_SIGNING needs a trusted one)
        untrusted.conn.setup_signing(KEY, sign_outgoing=True, link_id=1)
        assert untrusted.ack_for(untrusted.command_frame()).result == mavlink.MAV_RESULT_ACCEPTED

        out = v.stop_autopilot()
        c = _counters(out)
        print(f"signing run 1 counters: {c}")
        assert c["replayed"] == 1 and c["bad signature"] == 1
        assert c["unsigned,"] == 2  # the unsigned COMMAND_LONG and PARAM_SET
        # signed accepted: the command, two PARAM_REQUEST_READs, the untrusted link's command
        assert c["accepted,"] == 1 and c["refused;"] == 1 and c["signed accepted"] == 4

        # 8. restart: the key is loaded, the vehicle signs at once, signed accepted, unsigned refused
        api.drain()  # nothing of the last run may be taken for this one's
        v.start_autopilot()
        assert "signing on (key loaded" in v.wait_started()
        hb = api.heartbeat(60.0)
        assert _signed(hb)
        assert api.ack_for(api.command_frame()).result == mavlink.MAV_RESULT_ACCEPTED
        assert api.ack_for(_command(plain, target=v.sysid)) is None
        out = v.stop_autopilot()
        assert _counters(out)["unsigned,"] >= 1

        # 9. --no-signing: the key is ignored for this run (unsigned commands work) but kept on disk
        api.drain()
        v.start_autopilot("--no-signing")
        assert "off for this run" in v.wait_started()
        api.conn.disable_signing()
        assert not _signed(api.heartbeat(60.0))
        assert api.ack_for(_command(plain, target=v.sysid)).result == mavlink.MAV_RESULT_ACCEPTED
        v.stop_autopilot()
        assert key_file.exists()

        # 10. back on; the zero key (MAVProxy's 'signing remove') switches it off and deletes the key
        api.drain()
        v.start_autopilot()
        assert "signing on (key loaded" in v.wait_started()
        api.conn.setup_signing(KEY, sign_outgoing=True, link_id=0)
        assert _signed(api.heartbeat(60.0))
        api.conn.mav.setup_signing_send(v.sysid, 1, [0] * 32, 0)
        api.conn.disable_signing()  # as MAVProxy's 'signing remove' does: the answer comes unsigned
        api.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == "Signing: off, key removed", 5.0, "off")
        assert not _signed(api.heartbeat(5.0))
        assert api.ack_for(_command(plain, target=v.sysid)).result == mavlink.MAV_RESULT_ACCEPTED
        assert not key_file.exists()
        v.stop_autopilot()
    finally:
        for g in (api, untrusted):
            if g is not None:
                g.close()
        v.close()


@pytest.mark.timeout(300)
def test_mavproxy_signing_setup_then_its_commands_are_accepted(tmp_path):
    """MAVProxy on the API link: ``signing setup PASSPHRASE``; then its signed commands work, unsigned ones do not."""
    v = Vehicle(tmp_path)
    mp = observer = None
    key = hashlib.sha256(b"quadsim-test").digest()  # MAVProxy's key: SHA-256 of the passphrase
    try:
        v.start_autopilot()
        mp = MavProxy(v.api_port, tmp_path)
        mp.expect(r"Detected vehicle (\d+):(\d+)", 120.0)
        mp.expect(r"Received \d+ parameters", 60.0)
        mark = mp.send("signing setup quadsim-test")
        mp.expect(r"Setup signing key", 10.0, since=mark)
        # an observer on the untrusted link with the same key sees the vehicle sign
        observer = Gcs(f"udpout:127.0.0.1:{v.untrusted_port}", v.sysid)
        observer.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # learnt
        observer.heartbeat(10.0)
        # only now: mavutil replaces its encoder (and drops its signing setup) on its first MAVLink 2 frame
        observer.conn.setup_signing(key, sign_outgoing=True, link_id=5)
        assert _signed(observer.heartbeat(5.0))
        assert stat.S_IMODE((v.state / SIGNING_FILE).stat().st_mode) == 0o600
        # MAVProxy's commands, now signed, are carried out
        mark = mp.send("long SET_MESSAGE_INTERVAL 30 100000")  # ATTITUDE at 10 Hz (REQUEST_MESSAGE's ACK is not shown)
        mp.expect(r"Got COMMAND_ACK: SET_MESSAGE_INTERVAL: ACCEPTED", 10.0, since=mark)
        mp.send("param set MIS_TAKEOFF_ALT 4.5")
        observer.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT"
                      and abs(m.param_value - 4.5) < 1e-5, 10.0, "MIS_TAKEOFF_ALT = 4.5")  # fmt: skip
        # MAVProxy without the key ('signing disable' stops signing locally): its commands are refused
        mp.send("signing disable")
        time.sleep(0.5)
        mark = mp.send("param set MIS_TAKEOFF_ALT 6")
        time.sleep(2.0)
        assert observer.param("MIS_TAKEOFF_ALT") == pytest.approx(4.5)
        out = v.stop_autopilot()
        c = _counters(out)
        print(f"MAVProxy signing counters: {c}")
        assert c["accepted,"] == 1 and c["unsigned,"] >= 1 and c["signed accepted"] >= 2
    finally:
        if mp is not None:
            mp.stop()
        if observer is not None:
            observer.close()
        v.close()


def test_cli_wipe_removes_the_key_and_a_bad_trusted_link_is_an_argument_error(tmp_path, capsys):
    from autopilot.cli import main as cli_main
    from autopilot.cli import wipe_state

    state = StateDir(tmp_path)
    assert Signing(SigningKeyStore(state), 1, 1).setup(_setup_msg(KEY, 0), trusted=True)[0]
    assert SIGNING_FILE in wipe_state(tmp_path) and not state.file(SIGNING_FILE).exists()
    assert cli_main(["--instance", "3", "--signing-trusted-link", "udpin:127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "no such link is open" in err and "udpout:127.0.0.1:14543" in err
