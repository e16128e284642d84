"""Zenoh keys, session configuration, typed publish/subscribe/query helpers.

Keys: ``quad/<sysid>/<part>`` with the parts :data:`TRUTH`,
:data:`CONTROL_STATUS`, :data:`SIM_PAYLOAD` and :data:`SIM_RESET`; instance
*i* has system id ``1 + i`` (as on MAVLink).

Sessions run in peer mode with multicast scouting off, listening and
connecting only where told (:func:`make_config`); for several hosts a zenoh
JSON5 config file replaces all of it (routers, other endpoints).

Port scheme (loopback TCP): role *r* of instance *i* listens on
``7450 + 10 * i + r`` with r = 0 sitl, 1 flightstack, 2 groundstation
(:func:`zenoh_port`, computed with the MAVLink ports in :mod:`protocols.ports`).
:func:`default_endpoints` gives the mesh: sitl listens;
flightstack listens and connects to sitl; groundstation connects to both
(zenoh peers do not forward for each other, so every pair is linked).

Closing: a callback subscriber or queryable still declared at interpreter
exit hangs it. Open sessions as ``with zenoh.open(cfg) as session:`` or call
``undeclare()`` / ``session.close()`` before exiting.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from . import messages as msgs
from .messages import DecodeError, EncodeError, decode, encode
from .ports import MAX_INSTANCE, ROLES, sysid_of, zenoh_port  # noqa: F401 - re-exported

ROOT = "quad"
TRUTH = "truth"
CONTROL_STATUS = "control/status"
SIM_PAYLOAD = "sim/payload"
SIM_RESET = "sim/reset"

_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


def key(sysid: int, *parts: str) -> str:
    """``key(1, TRUTH) -> "quad/1/truth"``; parts may hold '/', never wildcards."""
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
        raise ValueError(f"sysid must be an integer in 1..255, got {sysid!r}")
    if not parts:
        raise ValueError("key needs at least one part after the system id")
    chunks = []
    for part in parts:
        for c in str(part).split("/"):
            if not _CHUNK.match(c):
                raise ValueError(f"bad key part {part!r} (chunks of [A-Za-z0-9_-.], no wildcards)")
            chunks.append(c)
    return "/".join((ROOT, str(sysid), *chunks))


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{int(port)}"


def sim_endpoint(instance: int = 0) -> str:
    """Loopback endpoint the simulator of ``instance`` listens on."""
    return endpoint(zenoh_port("sitl", instance))


def flightstack_endpoint(instance: int = 0) -> str:
    """Loopback endpoint the flight stack of ``instance`` listens on."""
    return endpoint(zenoh_port("flightstack", instance))


def default_endpoints(role: str, instance: int = 0) -> tuple[list[str], list[str]]:
    """(listen, connect) of ``role`` in the default loopback mesh of ``instance``."""
    sitl, fs = sim_endpoint(instance), flightstack_endpoint(instance)
    if role == "sitl":
        return [sitl], []
    if role == "flightstack":
        return [fs], [sitl]
    if role == "groundstation":
        return [], [sitl, fs]
    raise ValueError(f"role must be one of {sorted(ROLES)}, got {role!r}")


def _endpoints(name: str, eps: list[str] | None) -> list[str]:
    eps = list(eps or [])
    for e in eps:
        if not isinstance(e, str) or not re.match(r"^[a-z0-9]+/.+", e):
            raise ValueError(f"{name}: not a zenoh endpoint (e.g. tcp/127.0.0.1:7450): {e!r}")
    return eps


def make_config(
    listen: list[str] | None,
    connect: list[str] | None,
    config_file: str | None = None,
) -> zenoh.Config:
    """Peer-mode config: multicast scouting off, listen/connect only on the given endpoints.

    With ``config_file`` the zenoh JSON5 file is loaded instead and used as
    it is (mode, endpoints, scouting: the multi-host set-up), and
    ``listen``/``connect`` are ignored.
    """
    if config_file is not None:
        return zenoh.Config.from_file(str(config_file))
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(_endpoints("listen", listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(_endpoints("connect", connect)))
    return cfg


# --- receive-side sequence accounting -----------------------------------------------------


class SequenceCounter:
    """Counts gaps, duplicates and reordering of received sequence numbers.

    ``gaps`` is the number of sequence numbers skipped when one arrives ahead
    of the next expected; a skipped one that arrives later counts as
    ``reordered`` (so ``lost = gaps - reordered``). A number seen before
    (within the last ``window``) is a ``duplicate``. A jump back by more than
    the window is a publisher restart: counted in ``restarts`` and tracking
    starts over from it.
    """

    def __init__(self, window: int = 1024):
        if window < 1:
            raise ValueError("window must be >= 1")
        self.window = window
        self._mask_all = (1 << window) - 1
        self.reset()

    def reset(self) -> None:
        self.received = 0
        self.gaps = 0
        self.duplicates = 0
        self.reordered = 0
        self.restarts = 0
        self.last: int | None = None  # highest seq seen
        self._seen = 0  # bit k: last - k has been seen

    @property
    def lost(self) -> int:
        return self.gaps - self.reordered

    def update(self, seq: int) -> str:
        """Account one ``seq``: returns "ok", "gap", "duplicate", "reordered" or "restart"."""
        self.received += 1
        last = self.last
        if last is None:
            self.last, self._seen = seq, 1
            return "ok"
        d = seq - last
        if d == 1:
            self.last = seq
            self._seen = ((self._seen << 1) | 1) & self._mask_all
            return "ok"
        if d > 1:
            self.gaps += d - 1
            self.last = seq
            self._seen = ((self._seen << d) | 1) & self._mask_all if d < self.window else 1
            return "gap"
        k = -d
        if k < self.window:
            bit = 1 << k
            if self._seen & bit:
                self.duplicates += 1
                return "duplicate"
            self._seen |= bit
            self.reordered += 1
            return "reordered"
        self.restarts += 1
        self.last, self._seen = seq, 1
        return "restart"

    def as_dict(self) -> dict:
        return {"received": self.received, "gaps": self.gaps, "lost": self.lost,
                "duplicates": self.duplicates, "reordered": self.reordered,
                "restarts": self.restarts}


# --- typed helpers ------------------------------------------------------------------------


@dataclass
class RxStats:
    """What a typed subscriber saw: sequence accounting plus the samples it dropped."""

    seq: SequenceCounter = field(default_factory=SequenceCounter)
    decode_errors: int = 0
    callback_errors: int = 0
    last_error: str = ""


def declare_publisher(session: zenoh.Session, key_expr: str, *, block: bool = False,
                      express: bool = False) -> zenoh.Publisher:
    """A publisher; ``block=True`` waits when the link is congested instead of dropping
    (the zenoh default is to drop, right for real-time streams; drops show as gaps)."""
    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    return session.declare_publisher(key_expr, congestion_control=cc, express=express)


class BatchPublisher:
    """Publishes encoded messages in batches (:func:`protocols.messages.encode_batch`).

    ``put(data)`` queues one encoded message; the queue goes out as one zenoh
    sample once it holds ``max_count`` messages or its oldest is ``max_age_s``
    old (wall clock, checked at each put), and on :meth:`flush`. A queue of one
    goes out as the plain message. With the defaults a stream leaves at ~100 Hz
    of wall clock whatever its rate: 5 samples per batch for 500 Hz in real
    time, ~60 for an unpaced lockstep pair at 12 times real time (each put with
    a subscriber cost its caller ~100 us plus the bytes; batches of 10 cost
    the unpaced pair 15 % of its speed). ``max_count = 1`` publishes every
    message at once.
    """

    def __init__(self, publisher, max_count: int = 100, max_age_s: float = 0.01,
                 clock: Callable[[], float] = time.monotonic):
        if not 1 <= max_count <= msgs.MAX_BATCH:
            raise ValueError(f"max_count must be in 1..{msgs.MAX_BATCH}, got {max_count}")
        self.publisher = publisher
        self.max_count = max_count
        self.max_age_s = max_age_s
        self._clock = clock
        self._items: list[bytes] = []
        self._t_first = 0.0
        self.samples_put = 0  # zenoh samples sent

    def put(self, data: bytes) -> None:
        items = self._items
        if not items:
            self._t_first = self._clock()
        items.append(data)
        if len(items) >= self.max_count or self._clock() - self._t_first >= self.max_age_s:
            self.flush()

    def flush(self) -> None:
        items = self._items
        if not items:
            return
        self._items = []
        payload = items[0] if len(items) == 1 else msgs.encode_batch(items)
        self.publisher.put(payload)
        self.samples_put += 1

    @property
    def pending(self) -> int:
        return len(self._items)


def declare_typed_subscriber(
    session: zenoh.Session,
    key_expr: str,
    cls: type,
    callback: Callable,
    stats: RxStats | None = None,
) -> zenoh.Subscriber:
    """Subscriber that decodes each sample as ``cls`` and calls ``callback(msg)``.

    Runs on a zenoh thread. Undecodable samples and callback exceptions are
    counted in ``stats`` and dropped; they never reach zenoh.
    """
    st = stats if stats is not None else RxStats()

    def on_sample(sample) -> None:
        try:
            batch = msgs.decode_all(sample.payload, cls)  # one message or a batch
        except DecodeError as exc:
            st.decode_errors += 1
            st.last_error = str(exc)
            return
        for msg in batch:
            st.seq.update(msg.seq)
            try:
                callback(msg)
            except Exception as exc:  # noqa: BLE001 - a user callback must not kill zenoh
                st.callback_errors += 1
                st.last_error = f"{type(exc).__name__}: {exc}"

    return session.declare_subscriber(key_expr, on_sample)


def wait_matching(entity, timeout_s: float) -> bool:
    """Wait until a Publisher/Querier sees a matching Subscriber/Queryable (bounded)."""
    deadline = time.monotonic() + timeout_s
    while not entity.matching_status.matching:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)
    return True


class RequestError(RuntimeError):
    """A request without a valid reply: none in time, an error reply, or a bad payload."""


def decode_query(query: zenoh.Query, cls: type):
    """The request carried by ``query`` (raises DecodeError, e.g. for no payload)."""
    if query.payload is None:
        raise DecodeError("query without a payload")
    return decode(query.payload, cls)


def reply(query: zenoh.Query, msg) -> None:
    """Answer ``query`` with an encoded message on the query's own key."""
    query.reply(query.key_expr, encode(msg))


def declare_typed_queryable(
    session: zenoh.Session,
    key_expr: str,
    request_cls: type,
    handler: Callable,
) -> zenoh.Queryable:
    """Queryable that decodes a ``request_cls`` and replies with ``handler(request)``.

    Runs on a zenoh thread; for handling in the owner's loop instead, declare
    a channel queryable (``session.declare_queryable(key)``), poll it with
    ``try_recv()`` and use :func:`decode_query` / :func:`reply`. A bad request
    or a handler exception is answered with a zenoh error reply (its text).
    """

    def on_query(query) -> None:
        try:
            req = decode_query(query, request_cls)
            out = handler(req)
            query.reply(query.key_expr, encode(out))
        except Exception as exc:  # noqa: BLE001 - answer, never raise into zenoh
            try:
                query.reply_err(f"{type(exc).__name__}: {exc}".encode())
            except Exception:  # noqa: BLE001 - the querier may be gone
                pass
        finally:
            query.drop()

    return session.declare_queryable(key_expr, on_query)


def request(session: zenoh.Session, key_expr: str, msg, reply_cls: type,
            timeout_s: float = 2.0):
    """Send ``msg`` as a query and return the first reply decoded as ``reply_cls``.

    Raises :class:`RequestError` when nothing answers within ``timeout_s``,
    when the replier answers with an error, or when the reply is undecodable.
    """
    try:
        payload = encode(msg)
    except EncodeError as exc:
        raise RequestError(f"cannot encode the request: {exc}") from exc
    errors = []
    for rep in session.get(key_expr, payload=payload, timeout=timeout_s):
        if rep.ok is not None:
            try:
                return decode(rep.ok.payload, reply_cls)
            except DecodeError as exc:
                errors.append(f"bad reply: {exc}")
        else:
            errors.append(f"error reply: {rep.err.payload.to_string()}")
    if errors:
        raise RequestError(f"{key_expr}: " + "; ".join(errors))
    raise RequestError(f"{key_expr}: no reply (no queryable reachable, or none within "
                       f"{timeout_s} s)")
