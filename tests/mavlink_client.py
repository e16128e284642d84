"""What the process tests' pymavlink ground stations share: free loopback UDP ports,
draining the socket, and a COMMAND_LONG that waits for its COMMAND_ACK (bounded)."""

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")

NAN = float("nan")


def udp_port() -> int:
    """A free loopback UDP port (the kernel's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def drain(m) -> None:
    """Drop the telemetry queued while the test was not reading (a full UDP buffer
    would drop the COMMAND_ACK about to be waited for)."""
    while m.recv_match(blocking=False) is not None:
        pass


def pump(m, seconds: float) -> None:
    """Read (and drop) what arrives for ``seconds``: a wait that keeps the UDP buffer
    empty. The vehicle's telemetry fills the default buffer in ~1 s, after which the
    kernel drops datagrams, a STATUSTEXT among them (sent once, as by PX4)."""
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        m.recv_match(blocking=True, timeout=min(0.1, left))


def command(m, cmd, *params, timeout_s=5.0):
    """COMMAND_LONG to system 1, component 1 (unset params NaN); the ACK's result."""
    drain(m)
    m.mav.command_long_send(1, 1, cmd, 0, *(list(params) + [NAN] * (7 - len(params))))
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == cmd:
            return ack.result
    raise AssertionError(f"no COMMAND_ACK for {cmd}")
