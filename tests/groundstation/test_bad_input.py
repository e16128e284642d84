"""Bad arguments to the ground-station CLI: a one-line error, exit code 2, no traceback."""

import socket

import pytest

from tests.groundstation.conftest import gs
from tests.mavlink_client import udp_port as _free_udp


def _free_tcp() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def garbage(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    for name in ("x.rrd", "x.tlog", "x.txt"):
        (d / name).write_bytes(b"this is not a flight log\n" * 10)
    (d / "empty.rrd").write_bytes(b"")
    return d


CASES = [
    (["mission", "circle", "--radius", "-2", "--speed", "1"], "--radius"),
    (["mission", "circle", "--radius", "2", "--speed", "0"], "--speed"),
    (["mission", "circle", "--radius", "2", "--speed", "nan"], "--speed"),
    (["mission", "circle", "--radius", "2", "--speed", "1", "--laps", "0"], "--laps"),
    (["mission", "hover", "--hold", "-1"], "--hold"),
    (["mission", "hover", "--alt", "abc"], "--alt"),
    (["mission", "orbit"], "invalid choice"),
    (["status", "--instance", "100"], "unknown instance"),
    (["status", "--instance", "-1"], "unknown instance"),
    (["takeoff"], "--alt"),
    (["payload", "drop", "--mass", "0.5"], "--height"),
    (["payload", "drop", "--mass", "-0.5", "--height", "1"], "--mass"),
    (["payload", "drop", "--mass", "0.5", "--height", "1", "--point", "0.2"], "--point"),
    (["payload", "drop", "--mass", "0.5", "--height", "1", "--point", "5,5"], "--point"),
    (["report", "/nonexistent/flight.rrd"], "no such file"),
    (["replay", "/nonexistent/flight.rrd"], "no such file"),
    (["log"], "--out"),
    (["demo", "--controller", "pid"], "--controller"),
    (["frobnicate"], "invalid choice"),
    ([], "required"),
]


@pytest.mark.parametrize("argv,needle", CASES, ids=[" ".join(c[0]) or "none" for c in CASES])
def test_bad_arguments_exit_2_with_one_line(argv, needle):
    r = gs(*argv, timeout=30)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("groundstation") and needle in lines[0], lines[0]


def test_demo_with_an_unknown_sensing_profile_exits_2_with_its_simulator_s_line(tmp_path):
    """The demo passes --sensing to its simulator, which refuses an unknown profile:
    the demo ends with that one line (naming the option and the profiles), exit 2."""
    r = gs("demo", "--sensing", "no-such", "--free-ports", "--out", tmp_path / "demo",
           timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith("groundstation demo: error: --sensing: 'no-such' is not a "
                               "sensing profile (sensing.profiles: mocap"), lines[0]


@pytest.mark.parametrize("name", ["x.rrd", "x.tlog", "x.txt", "empty.rrd"])
def test_report_of_a_bad_file_exits_2(garbage, name):
    r = gs("report", garbage / name, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_no_vehicle_answering_exits_2():
    port = _free_udp()
    r = gs("status", "--connect", f"udpout:127.0.0.1:{port}", "--timeout", "1.5", timeout=30)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"groundstation status: error: no vehicle (system 1) answered on "
                                f"udpout:127.0.0.1:{port} within 1.5 s")
    r = gs("mission", "hover", "--arm", "--no-log", "--connect", f"udpout:127.0.0.1:{port}",
           "--timeout", "1", timeout=30)
    assert r.returncode == 2 and "no vehicle" in r.stderr and "Traceback" not in r.stderr


def test_no_simulator_answering_exits_2():
    ep = f"tcp/127.0.0.1:{_free_tcp()}"
    r = gs("payload", "drop", "--mass", "0.5", "--height", "0.8", "--zenoh-connect", ep,
           "--timeout", "1.5", timeout=30)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "no simulator answered" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_log_port_in_use_exits_2(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = gs("log", "--out", tmp_path, "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1",
               timeout=30)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "cannot open" in r.stderr and "Traceback" not in r.stderr
