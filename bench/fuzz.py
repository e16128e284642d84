"""Hostile input against every listening socket of the SITL pair (issue 8).

python -m bench.fuzz [--seconds S] [--seed N] [--json PATH]

Starts ``sitl start`` (idle, real time) and ``flightstack start`` (ground-station
links on free UDP ports) itself, then fuzzes, socket by socket, for about
``S`` seconds each: the HIL TCP server (first as the only client, before the
flight stack connects, then as a second client while it is connected), the
vehicle's GCS and API UDP links (MAVLink), and the simulator's zenoh
queryables ``sim/payload`` and ``sim/reset``. After each socket it checks
that both processes still run and still serve (a valid request answered),
and prints a table: socket, inputs sent, bytes, crashes, still serving, RSS
of each process before/after (MB, ``/proc/<pid>/status`` VmRSS).

The generators are seeded (``random.Random``) and reusable:
:func:`mavlink_frames`, :func:`hil_chunks`, :func:`payload_queries`,
:func:`reset_queries`; the senders :class:`UdpPeer` (a MAVLink UDP client
that also parses the answers), :func:`fuzz_udp`, :func:`fuzz_hil`,
:func:`fuzz_zenoh`.
"""

from __future__ import annotations

import math
import random
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocols import mavlink as pmav
from protocols import messages as msgs
from protocols import zenoh_link as zl
from protocols.cli import Parser, positive_float

from .common import write_json

M = pmav.mavlink
VEHICLE_SYSID = 1
VEHICLE_COMPID = 1
NAN = float("nan")
INF = float("inf")

#: Parameters the flight stack has (PX4 names of its commander section).
REAL_PARAMS = ("MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "MPC_XY_VEL_MAX", "MPC_LAND_SPEED",
               "RTL_RETURN_ALT", "MC_ORBIT_RAD_MAX", "COM_DL_LOSS_T")
#: Names no parameter has (16 chars at most on the wire). Not lower case: the vehicle
#: looks a name up exactly, else upper cased (``mis_takeoff_alt`` is a real one).
BOGUS_PARAMS = (b"NO_SUCH_PARAM", b"", b"\x00", b"MIS_TAKEOFF_ALTX", b"MIS_TAKEOFF_AL",
                b"\xff\xfe\xc3\x28", "\u00e9\u00e8\u00fc\u4e2d".encode(), b" " * 16,
                b"%s%s%n", b"../../etc/passwd")

#: Hostile float values: NaN, infinities, float32 extremes, subnormals, signed zero.
HOSTILE_FLOATS = (NAN, INF, -INF, 1e38, -1e38, 3.4e38, -3.4e38, 1e-45, -0.0, 0.0, 1.0, -1.0,
                  65535.0, 2.0**31, -(2.0**31))

#: Commands the vehicle does not implement (not in MAV_CMD, or in it but unsupported).
UNKNOWN_COMMANDS = (0, 1, 7, 999, 12345, 31999, 40000, 65535)
#: Commands the vehicle implements (hostile parameters are sent, never a valid arm).
KNOWN_COMMANDS = (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                  M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_ORBIT, M.MAV_CMD_DO_REPOSITION,
                  M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_REQUEST_MESSAGE,
                  M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL,
                  M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                  M.MAV_CMD_REQUEST_PROTOCOL_VERSION, M.MAV_CMD_MISSION_START)

#: Message types never sent at random: a valid one could arm the vehicle or fly it
#: off (the hostile variants of the commands are sent by their own generators).
_SKIP_IDS = frozenset({M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT})

_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}


def rss_mb(pid: int) -> float:
    """Resident set size of a process, MB (VmRSS of /proc/<pid>/status); NaN if gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return NAN


# --- MAVLink frames ---------------------------------------------------------------------------


class Packer:
    """pymavlink packing with a given source (255/190 = a ground station by default)."""

    def __init__(self, src_system: int = 255, src_component: int = 190):
        self.mav = M.MAVLink(None, srcSystem=src_system, srcComponent=src_component)

    def pack(self, msg, *, v1: bool = False) -> bytes:
        return bytes(msg.pack(self.mav, force_mavlink1=v1))


def _rand_value(rng: random.Random, ftype: str, alen: int, hostile: bool):
    def one():
        if ftype in ("float", "double"):
            return rng.choice(HOSTILE_FLOATS) if hostile or rng.random() < 0.5 else rng.uniform(
                -1e4, 1e4)
        lo, hi = _INT_RANGES[ftype]
        if hostile or rng.random() < 0.5:
            return rng.choice((lo, hi, 0, 1, hi // 2 + 1))
        return rng.randint(lo, hi)

    if ftype == "char":
        n = max(alen, 1)
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, n)))
    if alen > 1:
        return [one() for _ in range(alen)]
    return one()


def random_message(rng: random.Random, cls=None, hostile: bool = True, target: int | None = None):
    """A message of a random (or the given) type, fields random with hostile extremes."""
    if cls is None:
        cls = _MSG_CLASSES[rng.randrange(len(_MSG_CLASSES))]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    kw = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        kw[name] = _rand_value(rng, ftype, lengths[name], hostile)
        if target is not None and name == "target_system":
            kw[name] = target
    return cls(**kw)


_MSG_CLASSES = tuple(c for i, c in sorted(M.mavlink_map.items()) if i not in _SKIP_IDS)


def _cmd_long(target: int, command: int, params, comp: int = VEHICLE_COMPID):
    return M.MAVLink_command_long_message(target, comp, command, 0, *params)


def _cmd_int(target: int, command: int, p, x: int, y: int, z: float, frame: int = 0,
             comp: int = VEHICLE_COMPID):
    return M.MAVLink_command_int_message(target, comp, frame, command, 0, 0, *p[:4], x, y, z)


def _hostile_params(rng: random.Random, n: int = 7) -> list[float]:
    return [rng.choice(HOSTILE_FLOATS) for _ in range(n)]


def _mission_item_int(seq: int, rng: random.Random, hostile: bool):
    lat, lon = int(47.3977 * 1e7), int(8.5456 * 1e7)
    p = _hostile_params(rng, 4) if hostile else [0.0, 0.0, 0.0, NAN]
    z = rng.choice(HOSTILE_FLOATS) if hostile else 10.0 + 488.0
    cmd = rng.choice((M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TURNS, M.MAV_CMD_NAV_LAND,
                      M.MAV_CMD_DO_CHANGE_SPEED, 0, 65535))
    frame = rng.choice((M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_INT,
                        M.MAV_FRAME_LOCAL_NED, 255))
    x = rng.choice((lat, 0, 2**31 - 1, -(2**31), 900000000)) if hostile else lat
    y = rng.choice((lon, 0, 2**31 - 1, -(2**31), 1800000001)) if hostile else lon
    return M.MAVLink_mission_item_int_message(VEHICLE_SYSID, VEHICLE_COMPID, seq, frame, cmd,
                                              0, 1, *p, x, y, z, rng.choice((0, 0, 1, 2, 255)))


def _truncate(rng: random.Random, frame: bytes) -> bytes:
    return frame[:rng.randrange(1, len(frame))]


def _lying_length(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    b[1] = rng.choice((0, 255, min(255, b[1] + 1), max(0, b[1] - 1)))
    return bytes(b)


def _bad_crc(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    i = rng.randrange(len(b) - 2, len(b)) if rng.random() < 0.5 else rng.randrange(1, len(b))
    b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def _signed(rng: random.Random, frame: bytes) -> bytes:
    """The signed flag set and 13 bytes of garbage signature (CRC left as it was)."""
    b = bytearray(frame)
    b[2] |= M.MAVLINK_IFLAG_SIGNED
    return bytes(b) + bytes(rng.randrange(256) for _ in range(M.MAVLINK_SIGNATURE_BLOCK_LEN))


def _valid_frames(rng: random.Random, pk: Packer) -> tuple[str, bytes]:
    """One valid (CRC-correct) frame of a hostile kind: ``(kind, bytes)``."""
    r = rng.random()
    t = VEHICLE_SYSID
    if r < 0.30:
        return "hostile_fields", pk.pack(random_message(rng, target=rng.choice((t, t, 0, 42))))
    if r < 0.36:
        cnt = rng.choice((65535, 65535, 501, 10000, 0, 3))
        mtype = rng.choice((0, 0, 1, 2, 255))
        return "mission_count", pk.pack(M.MAVLink_mission_count_message(t, 1, cnt, mtype))
    if r < 0.44:
        seq = rng.choice((0, 1, 2, 5, 499, 500, 65535))
        return "mission_item_int", pk.pack(_mission_item_int(seq, rng, rng.random() < 0.7))
    if r < 0.47:
        m = M.MAVLink_mission_request_int_message(t, 1, rng.choice((0, 1, 65535)), 0)
        return "mission_request", pk.pack(m)
    if r < 0.55:
        cmd = rng.choice(UNKNOWN_COMMANDS)
        return "command_unknown", pk.pack(_cmd_long(t, cmd, _hostile_params(rng)))
    if r < 0.63:
        other = rng.choice((2, 42, 254, 255))
        cmd = rng.choice(KNOWN_COMMANDS + (M.MAV_CMD_COMPONENT_ARM_DISARM,))
        if rng.random() < 0.5:
            return "command_other_sysid", pk.pack(_cmd_long(other, cmd, [1.0, 21196.0] + [0] * 5))
        return "command_other_sysid", pk.pack(_cmd_int(other, cmd, [1.0, 21196.0, 0, 0], 0, 0,
                                                       0.0))
    if r < 0.73:
        target = rng.choice((t, t, 0))
        cmd = rng.choice(KNOWN_COMMANDS)
        if rng.random() < 0.5:
            return "command_hostile", pk.pack(_cmd_long(target, cmd, _hostile_params(rng)))
        x = rng.choice((0, 2**31 - 1, -(2**31), 0x7FF80000, 900000001))
        y = rng.choice((0, 2**31 - 1, -(2**31), 0x7FF80000, 1800000001))
        frame = rng.choice((0, 3, 5, 6, 1, 255))
        return "command_hostile", pk.pack(_cmd_int(target, cmd, _hostile_params(rng, 4), x, y,
                                                   rng.choice(HOSTILE_FLOATS), frame))
    if r < 0.80:
        name = rng.choice(BOGUS_PARAMS)
        if rng.random() < 0.5:
            m = M.MAVLink_param_set_message(t, 1, name, rng.choice(HOSTILE_FLOATS),
                                            rng.choice((9, 6, 0, 255)))
            return "param_set_bogus", pk.pack(m)
        m = M.MAVLink_param_request_read_message(t, 1, name, rng.choice((-1, -1, 9999, 32767)))
        return "param_read_bogus", pk.pack(m)
    if r < 0.84:
        # A real name with a non-finite or absurd value: refused, old value kept.
        m = M.MAVLink_param_set_message(t, 1, rng.choice(REAL_PARAMS).encode(),
                                        rng.choice((NAN, INF, -INF, 1e38, -1e38, -1.0)), 9)
        return "param_set_hostile", pk.pack(m)
    if r < 0.92:
        vals = [rng.choice(HOSTILE_FLOATS) for _ in range(11)]
        frame = rng.choice((M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, 8, 0, 255))
        mask = rng.choice((0, 0xFFFF, 0x0DF8, 0x0DC7, rng.randrange(65536)))
        m = M.MAVLink_set_position_target_local_ned_message(
            rng.randrange(2**32), t, 1, frame, mask, *vals)
        return "setpoint_hostile", pk.pack(m)
    if r < 0.96:
        cls = rng.choice([c for c in _MSG_CLASSES if c.id < 256])
        return "mavlink1", pk.pack(random_message(rng, cls), v1=True)
    hb = M.MAVLink_heartbeat_message(rng.choice((6, 2, 255)), rng.choice((8, 12, 0)),
                                     rng.randrange(256), rng.randrange(2**32),
                                     rng.randrange(256), 3)
    return "heartbeat", pk.pack(hb)


def mavlink_frames(rng: random.Random, n: int, *, max_datagram: int = 65000
                   ) -> Iterator[tuple[str, bytes]]:
    """``n`` hostile inputs for a MAVLink UDP socket (or stream): ``(kind, bytes)``.

    About 45 % are valid frames of a hostile kind (NaN/inf/extreme fields,
    missions, commands, params, setpoints, MAVLink 1, heartbeats); the rest are
    random bytes, truncated frames, lying length bytes, frames with extra bytes
    past 280, bad CRCs, signed flags with garbage signatures, frames glued
    together, and now and then a datagram of ``max_datagram`` bytes.
    """
    pk = Packer()
    for _ in range(n):
        r = rng.random()
        if r < 0.45:
            yield _valid_frames(rng, pk)
            continue
        kind, frame = _valid_frames(rng, pk)
        if r < 0.55:
            yield "random_bytes", bytes(rng.randrange(256) for _ in range(rng.randint(1, 300)))
        elif r < 0.60:
            # Random bytes sprinkled with start markers (each one a frame candidate).
            b = bytearray(rng.randrange(256) for _ in range(rng.randint(10, 400)))
            for _ in range(rng.randint(1, 20)):
                b[rng.randrange(len(b))] = rng.choice((0xFD, 0xFE))
            yield "random_stx", bytes(b)
        elif r < 0.70:
            yield "truncated", _truncate(rng, frame)
        elif r < 0.76:
            yield "lying_length", _lying_length(rng, frame)
        elif r < 0.81:
            extra = bytes(rng.randrange(256) for _ in range(rng.randint(281, 1200)))
            yield "oversized", frame + extra
        elif r < 0.88:
            yield "bad_crc", _bad_crc(rng, frame)
        elif r < 0.93:
            yield "signed_garbage", _signed(rng, frame)
        elif r < 0.995:
            # Several frames in one datagram, one of them truncated in the middle.
            parts = [_valid_frames(rng, pk)[1] for _ in range(rng.randint(2, 6))]
            i = rng.randrange(len(parts))
            parts[i] = _truncate(rng, parts[i])
            yield "glued", b"".join(parts)
        else:
            fill = bytes((rng.randrange(256),)) * 64 if rng.random() < 0.5 else frame
            big = (fill * (max_datagram // len(fill) + 1))[:max_datagram]
            yield "datagram_64k", big


# --- HIL (TCP stream) --------------------------------------------------------------------------


def hil_chunks(rng: random.Random, n: int) -> Iterator[tuple[str, bytes]]:
    """Hostile chunks for the HIL stream: the MAVLink mix plus HIL_ACTUATOR_CONTROLS
    with NaN/inf/out-of-range controls and times (valid CRC), as the simulator's
    only client would send them."""
    pk = Packer(1, 1)
    frames = mavlink_frames(rng, n, max_datagram=16384)
    for _ in range(n):
        if rng.random() < 0.25:
            ctl = [rng.choice(HOSTILE_FLOATS) for _ in range(16)]
            t = rng.choice((0, 2**64 - 1, 2**63, 1, rng.randrange(2**40)))
            m = M.MAVLink_hil_actuator_controls_message(t, ctl, rng.randrange(256),
                                                        rng.choice((0, 1, 2**64 - 1)))
            yield "actuators_hostile", pk.pack(m)
        else:
            yield next(frames)


# --- zenoh queries -----------------------------------------------------------------------------


def _vec2(rng: random.Random) -> np.ndarray:
    return np.array([rng.choice((NAN, INF, -INF, 1e308, -1e308, 0.0, 0.05, 10.0)),
                     rng.choice((NAN, INF, 0.0, -0.05, 1e-320))])


def _corrupt(rng: random.Random, valid: bytes, other: bytes) -> tuple[str, bytes]:
    r = rng.random()
    if r < 0.2:
        return "random_bytes", bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))
    if r < 0.35:
        return "truncated", valid[:rng.randrange(0, len(valid))]
    if r < 0.45:
        return "padded", valid + bytes(rng.randint(1, 64))
    if r < 0.6:
        b = bytearray(valid)
        b[2] = rng.choice((0, 1, 2, 4, 6, 7, 255))  # wrong type id
        return "wrong_type", bytes(b)
    if r < 0.7:
        b = bytearray(valid)
        b[3] = rng.choice((0, 2, 255))  # wrong layout version
        return "wrong_version", bytes(b)
    if r < 0.8:
        return "wrong_magic", b"XX" + valid[2:]
    if r < 0.9:
        return "other_type", other  # a valid message of another type
    return "huge", bytes(rng.randrange(256) for _ in range(16)) * rng.randint(1000, 4000)


def payload_queries(rng: random.Random, n: int) -> Iterator[tuple[str, bytes | None]]:
    """``n`` hostile ``sim/payload`` query payloads (``None`` = a query without one)."""
    other = msgs.encode(msgs.ResetRequest("idle", 1))
    for _ in range(n):
        r = rng.random()
        if r < 0.03:
            yield "no_payload", None
            continue
        mass = rng.choice((NAN, INF, -INF, -1.0, 0.0, 5e-324, 1e308, 0.2, 0.2))
        height = rng.choice((NAN, INF, -INF, -1.0, 0.0, 1e308, 1e30, 0.5, 0.5))
        t = rng.choice((NAN, NAN, INF, -INF, -1.0, 0.0, 1e308, 1e9))
        req = msgs.PayloadRequest(mass, height, _vec2(rng), t, seq=rng.randrange(2**64))
        valid = msgs.encode(req)
        if r < 0.55:
            yield "hostile_fields", valid
        else:
            yield _corrupt(rng, valid, other)


def reset_queries(rng: random.Random, n: int) -> Iterator[tuple[str, bytes | None]]:
    """``n`` hostile ``sim/reset`` query payloads (valid resets keep the idle scenario)."""
    other = msgs.encode(msgs.PayloadRequest(0.2, 0.5, np.zeros(2)))
    names = ("", "idle", "no-such-scenario", "IDLE", "\u00e9\u4e2d", "x" * 255, "static\x00",
             "../idle")
    for _ in range(n):
        r = rng.random()
        if r < 0.03:
            yield "no_payload", None
            continue
        seed = rng.choice((-1, -(2**63), 2**63 - 1, 0, rng.randrange(2**32)))
        valid = msgs.encode(msgs.ResetRequest(rng.choice(names), seed))
        if r < 0.5:
            yield "hostile_fields", valid
        else:
            yield _corrupt(rng, valid, other)


# --- senders -----------------------------------------------------------------------------------


@dataclass
class Tally:
    """What one fuzz phase sent and got."""

    socket: str
    inputs: int = 0
    bytes: int = 0
    kinds: dict = field(default_factory=dict)
    replies: int = 0
    errors: dict = field(default_factory=dict)  # client-side send errors by type

    def add(self, kind: str, nbytes: int) -> None:
        self.inputs += 1
        self.bytes += nbytes
        self.kinds[kind] = self.kinds.get(kind, 0) + 1

    def error(self, exc: BaseException) -> None:
        k = type(exc).__name__
        self.errors[k] = self.errors.get(k, 0) + 1

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class UdpPeer:
    """A MAVLink client on a UDP socket aimed at one vehicle link; parses what comes back.

    The vehicle answers the address that wrote last, so the fuzz and the checks of
    one link go through the same peer.
    """

    def __init__(self, port: int, host: str = "127.0.0.1", src_system: int = 255):
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.link = pmav.Link(src_system, 190)
        self.packer = Packer(src_system, 190)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> UdpPeer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def send_msg(self, msg) -> None:
        self.send(self.packer.pack(msg))

    def poll(self) -> list:
        """The messages received so far (non-blocking)."""
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (BlockingIOError, ConnectionRefusedError):
                return out
            out += self.link.feed(data)

    def drain(self, quiet_s: float = 0.0) -> None:
        end = time.monotonic() + quiet_s
        while True:
            self.poll()
            if time.monotonic() >= end:
                return
            time.sleep(0.01)

    def collect(self, pred: Callable, timeout_s: float) -> list:
        """Every received message matching ``pred`` within ``timeout_s``."""
        got = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            got += [m for m in self.poll() if pred(m)]
            time.sleep(0.005)
        return got

    def wait(self, pred: Callable, timeout_s: float):
        """The first received message matching ``pred``, or None after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.poll():
                if pred(m):
                    return m
            time.sleep(0.005)
        return None

    def request(self, msg, pred: Callable, timeout_s: float = 2.0, tries: int = 1):
        self.drain()
        for _ in range(tries):
            self.send_msg(msg)
            got = self.wait(pred, timeout_s)
            if got is not None:
                return got
        return None


def is_type(name: str, **fields) -> Callable:
    def pred(m) -> bool:
        if m.get_type() != name:
            return False
        return all(getattr(m, k) == v for k, v in fields.items())
    return pred


def param_id(m) -> str:
    pid = m.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return pid.rstrip("\x00")


def fuzz_udp(peer: UdpPeer, frames, name: str, burst: int = 32, pause_s: float = 0.005) -> Tally:
    """Send every input of ``frames`` to ``peer``'s link, paced in bursts (the vehicle
    reads 64 datagrams per loop turn); answers are read and counted on the way."""
    tally = Tally(name)
    for i, (kind, data) in enumerate(frames):
        try:
            peer.send(data)
        except OSError as exc:  # EMSGSIZE, ECONNREFUSED (ICMP of an earlier datagram)
            tally.error(exc)
            continue
        tally.add(kind, len(data))
        if i % burst == burst - 1:
            tally.replies += len(peer.poll())
            time.sleep(pause_s)
    tally.replies += len(peer.poll())
    return tally


def fuzz_hil(port: int, chunks, name: str, *, per_connection: int = 50,
             connect_timeout_s: float = 0.5, read: bool = False) -> Tally:
    """Connect to the HIL server, send ``per_connection`` chunks, close; repeat until
    ``chunks`` is used up. A connection the server does not accept in time (its
    backlog is full while the flight stack is served) is counted in ``errors``.
    With ``read`` the simulator's samples are read (and counted in ``replies``)."""
    tally = Tally(name)
    it = iter(chunks)
    done = False
    while not done:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=connect_timeout_s)
        except OSError as exc:
            tally.error(exc)
            for _ in range(per_connection):  # the inputs of this connection are skipped
                if next(it, None) is None:
                    done = True
                    break
            continue
        link = pmav.Link(255, 190)
        with s:
            s.settimeout(0.01)
            for j in range(per_connection):
                item = next(it, None)
                if item is None:
                    done = True
                    break
                kind, data = item
                try:
                    s.sendall(data)
                except OSError as exc:
                    tally.error(exc)
                    break
                tally.add(kind, len(data))
                if read and j == 0:  # the sample the server sent on accepting us: the
                    got = 0              # trigger, then IMU and ground truth (two writes)
                    try:
                        while got < 3:
                            got += len(link.feed(s.recv(65536)))
                    except TimeoutError:
                        pass
                    except OSError as exc:
                        tally.error(exc)
                        break
                    finally:
                        tally.replies += got
    return tally


def fuzz_zenoh(session, key: str, queries, name: str, timeout_s: float = 2.0,
               batch: int = 20) -> tuple[Tally, dict]:
    """Send every query payload of ``queries`` to ``key``; collect the replies.

    Returns the tally and the outcome counts: ``ok`` (a reply that decodes),
    ``ok_undecodable``, ``err`` (a zenoh error reply) and ``silent`` (no reply
    within ``timeout_s``: a refusal that does not follow the protocol).
    ``samples`` keeps one example per (kind, outcome)."""
    tally = Tally(name)
    outcome = {"ok": 0, "ok_undecodable": 0, "err": 0, "silent": 0, "samples": {}}
    pending = []

    def settle() -> None:
        for kind, handler in pending:
            got = None
            for rep in handler:
                got = rep
                break
            if got is None:
                res, text = "silent", ""
            elif got.ok is not None:
                try:
                    text = repr(msgs.decode(got.ok.payload.to_bytes()))[:200]
                    res = "ok"
                except msgs.DecodeError as exc:
                    res, text = "ok_undecodable", str(exc)
            else:
                res, text = "err", got.err.payload.to_string()[:200]
            outcome[res] += 1
            outcome["samples"].setdefault(f"{kind}:{res}", text)
        pending.clear()

    for kind, payload in queries:
        kw = {} if payload is None else {"payload": payload}
        pending.append((kind, session.get(key, timeout=timeout_s, **kw)))
        tally.add(kind, 0 if payload is None else len(payload))
        if len(pending) >= batch:
            settle()
    settle()
    tally.replies = outcome["ok"] + outcome["err"]
    return tally, outcome


# --- checks ------------------------------------------------------------------------------------


def check_link(peer: UdpPeer, timeout_s: float = 2.0) -> dict:
    """The link still serves: REQUEST_MESSAGE(AUTOPILOT_VERSION) is ACKed and answered,
    a real parameter is read, and the refusals follow the protocol."""
    r = {}
    ack = peer.request(
        _cmd_long(VEHICLE_SYSID, M.MAV_CMD_REQUEST_MESSAGE,
                  [M.MAVLINK_MSG_ID_AUTOPILOT_VERSION] + [0.0] * 6),
        is_type("COMMAND_ACK", command=M.MAV_CMD_REQUEST_MESSAGE), timeout_s)
    r["request_message_ack"] = None if ack is None else int(ack.result)
    pv = peer.request(M.MAVLink_param_request_read_message(VEHICLE_SYSID, 1, b"MIS_TAKEOFF_ALT",
                                                           -1),
                      lambda m: m.get_type() == "PARAM_VALUE" and param_id(m) == "MIS_TAKEOFF_ALT",
                      timeout_s)
    r["param_read"] = None if pv is None else float(pv.param_value)
    ma = peer.request(M.MAVLink_mission_count_message(VEHICLE_SYSID, 1, 65535, 0),
                      is_type("MISSION_ACK"), timeout_s)
    r["mission_count_65535_ack"] = None if ma is None else int(ma.type)
    unk = peer.request(_cmd_long(VEHICLE_SYSID, 31999, [0.0] * 7),
                       is_type("COMMAND_ACK", command=31999), timeout_s)
    r["unknown_command_ack"] = None if unk is None else int(unk.result)
    peer.drain()
    peer.send_msg(_cmd_long(42, M.MAV_CMD_REQUEST_MESSAGE,
                            [M.MAVLINK_MSG_ID_AUTOPILOT_VERSION] + [0.0] * 6))
    r["other_sysid_acks"] = len(peer.collect(is_type("COMMAND_ACK"), 1.0))
    peer.drain()
    peer.send_msg(M.MAVLink_param_set_message(VEHICLE_SYSID, 1, b"NO_SUCH_PARAM", 1.0, 9))
    got = peer.collect(lambda m: m.get_type() in ("PARAM_VALUE", "STATUSTEXT"), 1.0)
    r["bogus_param_values"] = sum(1 for m in got if m.get_type() == "PARAM_VALUE"
                                  and param_id(m) == "NO_SUCH_PARAM")
    r["bogus_param_texts"] = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    r["serving"] = (r["request_message_ack"] == M.MAV_RESULT_ACCEPTED
                    and r["param_read"] is not None
                    and r["mission_count_65535_ack"] == M.MAV_MISSION_NO_SPACE
                    and r["unknown_command_ack"] == M.MAV_RESULT_UNSUPPORTED
                    and r["other_sysid_acks"] == 0 and r["bogus_param_values"] == 0
                    and bool(r["bogus_param_texts"]))
    return r


def _query(session, key: str, payload: bytes, cls, timeout_s: float = 3.0):
    for rep in session.get(key, payload=payload, timeout=timeout_s):
        if rep.ok is not None:
            return msgs.decode(rep.ok.payload.to_bytes(), cls)
        return rep.err.payload.to_string()
    return None


def check_zenoh(session, sysid: int = 1) -> dict:
    """The queryables still answer: a valid reset, a valid payload drop, a NaN mass and
    a garbage query (a refusal, never silence)."""
    r = {}
    reset = _query(session, zl.key(sysid, zl.SIM_RESET), msgs.encode(msgs.ResetRequest("idle")),
                   msgs.ResetReply)
    r["reset_ok"] = getattr(reset, "ok", None)
    nan = _query(session, zl.key(sysid, zl.SIM_PAYLOAD),
                 msgs.encode(msgs.PayloadRequest(NAN, 0.5, np.zeros(2))), msgs.PayloadReply)
    r["nan_mass"] = (f"ok={nan.ok} {nan.error}" if isinstance(nan, msgs.PayloadReply)
                     else f"err {nan}" if nan is not None else None)
    garbage = _query(session, zl.key(sysid, zl.SIM_PAYLOAD), b"\x00garbage", msgs.PayloadReply)
    r["garbage"] = (f"ok={garbage.ok} {garbage.error}" if isinstance(garbage, msgs.PayloadReply)
                    else f"err {garbage}" if garbage is not None else None)
    ok = _query(session, zl.key(sysid, zl.SIM_PAYLOAD),
                msgs.encode(msgs.PayloadRequest(0.2, 0.5, np.zeros(2))), msgs.PayloadReply)
    r["payload_ok"] = getattr(ok, "ok", None)
    # Leave the simulator as it was (no payload scheduled).
    reset = _query(session, zl.key(sysid, zl.SIM_RESET), msgs.encode(msgs.ResetRequest("idle")),
                   msgs.ResetReply)
    r["serving"] = bool(r["reset_ok"] and r["payload_ok"] and getattr(reset, "ok", False)
                        and r["nan_mass"] is not None and "ok=True" not in r["nan_mass"]
                        and "mass" in r["nan_mass"] and r["garbage"] is not None
                        and "ok=True" not in r["garbage"])
    return r


def truth_flows(recorder, wait_s: float = 1.0) -> int:
    """Truth messages received over ``wait_s`` (the simulator keeps publishing)."""
    n0 = len(recorder.truth)
    time.sleep(wait_s)
    return len(recorder.truth) - n0


# --- the CLI -----------------------------------------------------------------------------------


def _rate_count(seconds: float, per_s: float, lo: int = 50) -> int:
    return max(lo, int(seconds * per_s))


def _merge(total: Tally, part: Tally) -> None:
    total.inputs += part.inputs
    total.bytes += part.bytes
    total.replies += part.replies
    for k, v in part.kinds.items():
        total.kinds[k] = total.kinds.get(k, 0) + v
    for k, v in part.errors.items():
        total.errors[k] = total.errors.get(k, 0) + v


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(seconds: float = 10.0, seed: int = 0) -> dict:
    """Start the pair, fuzz every socket for ``seconds`` each, check after each one."""
    import zenoh

    from .sitl_pair import Pair, wait_for_line

    rng = random.Random(seed)
    gcs_local, api_local = udp_port(), udp_port()
    fs_args = ["--api-port", str(udp_port()), "--gcs-port", str(udp_port()),
               "--api-local-port", str(api_local), "--gcs-local-port", str(gcs_local)]
    rows = []
    pair = Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=True)
    try:
        def rss() -> dict:
            return {k: round(rss_mb(p.pid), 1) for k, p in (("sitl", pair.sitl), ("fs", pair.fs))
                    if p is not None}

        def row(tally: Tally, serving: bool, before: dict, extra: dict | None = None) -> None:
            crashes = sum(1 for p in (pair.sitl, pair.fs) if p is not None and p.poll() is not None)
            rows.append({**tally.as_dict(), "crashes": crashes, "serving": bool(serving),
                         "rss_before_mb": before, "rss_after_mb": rss(), **(extra or {})})

        pair.start_sitl()
        rss0 = rss()
        # HIL as the only client (no flight stack yet): connect, garbage, close, repeat.
        before = rss()
        tally = Tally("HIL TCP (alone)")
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            _merge(tally, fuzz_hil(pair.hil_port, hil_chunks(rng, 200), tally.socket,
                                   per_connection=20, read=True))
        pair.start_flightstack()
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        row(tally, truth_flows(pair.recorder) > 100, before)
        rss0["fs"] = rss()["fs"]
        # HIL as a second client while the flight stack is connected.
        before = rss()
        tally = fuzz_hil(pair.hil_port, hil_chunks(rng, _rate_count(seconds, 100)),
                         "HIL TCP (2nd)", per_connection=100, connect_timeout_s=0.3)
        row(tally, truth_flows(pair.recorder) > 100, before)
        for name, port in (("GCS UDP", gcs_local), ("API UDP", api_local)):
            before = rss()
            with UdpPeer(port) as peer:
                tally = Tally(name)
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    _merge(tally, fuzz_udp(peer, mavlink_frames(rng, 500), name))
                time.sleep(0.5)
                chk = check_link(peer)
            row(tally, chk["serving"], before, {"check": chk})
        with zenoh.open(zl.make_config(listen=[], connect=[pair.endpoint])) as session:
            for name, key, gen in (("zenoh sim/payload", zl.SIM_PAYLOAD, payload_queries),
                                   ("zenoh sim/reset", zl.SIM_RESET, reset_queries)):
                before = rss()
                tally = Tally(name)
                outcome_all: dict = {"samples": {}}
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    part, outcome = fuzz_zenoh(session, zl.key(1, key), gen(rng, 100), name)
                    _merge(tally, part)
                    outcome_all["samples"].update(outcome.pop("samples"))
                    for k, v in outcome.items():
                        outcome_all[k] = outcome_all.get(k, 0) + v
                chk = check_zenoh(session)
                row(tally, chk["serving"] and outcome_all.get("silent", 0) == 0, before,
                    {"outcome": outcome_all, "check": chk})
        rss1 = rss()
        flows = truth_flows(pair.recorder)
        logs = {"sitl": pair.log("sitl")[-3000:], "flightstack": pair.log("flightstack")[-3000:]}
    finally:
        pair.__exit__(None, None, None)
    growth = {k: round(rss1[k] - rss0[k], 1) for k in rss0}
    return {"seconds_per_socket": seconds, "seed": seed, "rows": rows, "rss_start_mb": rss0,
            "rss_end_mb": rss1, "rss_growth_mb": growth, "truth_per_s_at_end": flows,
            "log_tails": logs}


def table(rows: list[dict]) -> str:
    head = (f"{'socket':<22} {'inputs':>7} {'bytes':>10} {'crashes':>7} {'serving':>8} "
            f"{'sitl RSS MB':>15} {'fs RSS MB':>15}")
    lines = [head, "-" * len(head)]
    for r in rows:
        b, a = r["rss_before_mb"], r["rss_after_mb"]
        lines.append(
            f"{r['socket']:<22} {r['inputs']:>7} {r['bytes']:>10} {r['crashes']:>7} "
            f"{'yes' if r['serving'] else 'NO':>8} "
            f"{b.get('sitl', NAN):>6.1f}->{a.get('sitl', NAN):>6.1f} "
            f"{b.get('fs', NAN):>6.1f}->{a.get('fs', NAN):>6.1f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = Parser(prog="bench.fuzz", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=positive_float, default=10.0,
                    help="fuzzing time per socket (default 10)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    res = run(a.seconds, a.seed)
    print(table(res["rows"]))
    print(f"RSS growth over the run (MB): {res['rss_growth_mb']}")
    write_json(a.json, res)
    bad = any(r["crashes"] or not r["serving"] for r in res["rows"])
    return 1 if bad or not math.isfinite(sum(res["rss_growth_mb"].values())) else 0


if __name__ == "__main__":
    sys.exit(main())
