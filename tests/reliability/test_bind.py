"""Only loopback by default: the HIL server and the vehicle's GCS/API sockets listen on
127.0.0.1 unless told otherwise (``sitl start --hil-bind``, ``flightstack start --bind``),
read from the kernel's socket tables. The explicit option is honoured (checked with
127.0.0.2, still loopback: tests never touch another address); bad addresses exit 2."""

import os
import socket
import subprocess
import sys

import pytest

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil  # noqa: E402

from bench.sitl_pair import ROOT, Pair, wait_for_line  # noqa: E402
from tests.mavlink_client import udp_port as _udp_port  # noqa: E402


def _listening(proto: str, port: int) -> set[str]:
    """Local IPv4 addresses bound to ``port`` (TCP: LISTEN only) from /proc/net."""
    out = set()
    with open(f"/proc/net/{proto}") as fh:
        next(fh)
        for line in fh:
            f = line.split()
            addr, p = f[1].split(":")
            if int(p, 16) != port or (proto == "tcp" and f[3] != "0A"):
                continue
            out.add(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


@pytest.mark.parametrize("host", [None, "127.0.0.2"])
def test_sockets_bind_where_told_and_loopback_by_default(host):
    gcs_local, api_local = _udp_port(), _udp_port()
    fs_args = ["--api-port", str(_udp_port()), "--gcs-port", str(_udp_port()),
               "--api-local-port", str(api_local), "--gcs-local-port", str(gcs_local)]
    sitl_args = ["--scenario", "idle", "--speed", "1"]
    if host:
        fs_args += ["--bind", host]
        sitl_args += ["--hil-bind", host]
    expect = host or "127.0.0.1"
    with Pair(sitl_args, fs_args, record=False) as pair:
        if host:  # the flight stack must look for the simulator there
            pair.fs.terminate()
            pair.fs.wait(10)
            pair.fs_args = fs_args
            pair.fs = pair._popen(["flightstack.cli", "start", "--sim",
                                   f"tcp:{host}:{pair.hil_port}", "--zenoh-connect",
                                   pair.endpoint, "--zenoh-listen", pair.fs_endpoint,
                                   *fs_args], "flightstack")
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        wait_for_line(pair.log_dir / "flightstack.err", "connected to the simulator", 60,
                      pair.fs)
        assert _listening("tcp", pair.hil_port) == {expect}
        assert _listening("udp", gcs_local) == {expect}
        assert _listening("udp", api_local) == {expect}
        m = mavutil.mavlink_connection(f"udpout:{expect}:{gcs_local}", source_system=255)
        try:
            m.mav.heartbeat_send(6, 8, 0, 0, 0)
            assert m.wait_heartbeat(timeout=10) is not None
        finally:
            m.close()


@pytest.mark.parametrize("argv", [
    ["sitl.cli", "start", "--hil-bind", "localhost:1"],
    ["sitl.cli", "start", "--hil-bind", "999.1.1.1"],
    ["flightstack.cli", "start", "--bind", "not-an-ip"],
    ["flightstack.cli", "start", "--gcs-host", "1.2.3"],
])
def test_bad_bind_addresses_exit_2(argv):
    r = subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "IPv4" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
