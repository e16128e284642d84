"""Fixtures for the ground-station CLI tests: the real sitl (idle, real time) and
flightstack on free loopback ports, and a runner for ``groundstation`` as a
subprocess pointed at them."""

import os
import subprocess
import sys
from dataclasses import dataclass

import pytest

from bench.sitl_pair import ROOT, Pair, wait_for_line
from tests.mavlink_client import udp_port


def gs(*argv, timeout=120.0, extra_env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    """Run ``groundstation ARGV`` to completion (bounded)."""
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *map(str, argv)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, PYTHONUNBUFFERED="1", **(extra_env or {})), **kw)


def gs_popen(*argv, extra_env: dict | None = None, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "groundstation.cli", *map(str, argv)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1", **(extra_env or {})),
                            **kw)


@dataclass
class Vehicle:
    pair: Pair
    gcs_local: int  # the vehicle's GCS-link port (the CLI's default target)
    gcs_remote: int  # where the vehicle streams GCS telemetry (QGC's 14550)

    @property
    def args(self) -> list[str]:
        """The link options every vehicle command of the CLI gets."""
        return ["--connect", f"udpout:127.0.0.1:{self.gcs_local}", "--zenoh-connect",
                self.pair.endpoint, "--zenoh-connect", self.pair.fs_endpoint]


@pytest.fixture()
def vehicle():
    gcs_local, gcs_remote = udp_port(), udp_port()
    fs_args = ["--api-port", str(udp_port()), "--gcs-port", str(gcs_remote),
               "--api-local-port", str(udp_port()), "--gcs-local-port", str(gcs_local)]
    with Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=True) as pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        yield Vehicle(pair, gcs_local, gcs_remote)
