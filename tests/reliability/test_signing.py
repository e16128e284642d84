"""MAVLink 2 signing end to end (issue 8): the real sitl + flightstack with ``--signing-key``,
pymavlink clients over UDP, and ``groundstation`` with and without the key.

One vehicle serves the whole scenario (starting the pair is most of the time); the
counters are read from the flight stack's JSON summary once it has stopped.
"""

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from bench.sitl_pair import ROOT, Pair, last_json, wait_for_line
from protocols import mavlink as mav
from tests.mavlink_client import udp_port  # noqa: E402

M = mav.mavlink
PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # the file holds it: MAVProxy's derivation
WRONG = b"\x42" * 32
ARM, PREARM = M.MAV_CMD_COMPONENT_ARM_DISARM, 268435456
EPOCH_2015 = 1420070400


def gs(*argv, timeout=60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *map(str, argv)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))


def signature_ok(buf: bytes, key: bytes) -> bool:
    return hashlib.sha256(key + bytes(buf[:-6])).digest()[:6] == bytes(buf[-6:])


class Client:
    """A pymavlink packer/parser on a UDP socket; signs with ``key`` when given."""

    def __init__(self, port: int, key: bytes | None = None, link_id: int = 7, sysid: int = 245):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.addr = ("127.0.0.1", port)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
        if key is not None:
            sg = self.mav.signing
            sg.secret_key, sg.sign_outgoing, sg.link_id = key, True, link_id
            sg.timestamp = int((time.time() - EPOCH_2015) * 1e5)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True

    def drain(self) -> None:
        """Drop what is queued: unread telemetry fills the socket buffer, and the answer to
        the next request would be lost."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65536)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.05)

    def send(self, msg) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.send_raw(buf)
        return buf

    def send_raw(self, buf: bytes) -> None:
        self.drain()
        self.sock.sendto(buf, self.addr)

    def heartbeat(self) -> bytes:
        return self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                     0, 0, M.MAV_STATE_ACTIVE, 3))

    def arm(self, on: bool) -> bytes:
        return self.send(M.MAVLink_command_long_message(1, 1, ARM, 0, float(on), 0, 0, 0, 0,
                                                        0, 0))

    def frames(self, seconds: float, until=None) -> list:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for m in self.parser.parse_buffer(data) or []:
                if m.get_srcSystem() == 1:
                    out.append(m)
                    if until is not None and until(m):
                        return out
        return out

    def acks(self, seconds: float) -> list:
        return [m for m in self.frames(seconds) if m.get_type() == "COMMAND_ACK"]

    def armed(self) -> bool:
        self.drain()
        hb = [m for m in self.frames(1.5, lambda m: m.get_type() == "HEARTBEAT")
              if m.get_type() == "HEARTBEAT"]
        assert hb, "no HEARTBEAT from the vehicle"
        return bool(hb[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture()
def key_file(tmp_path):
    p = tmp_path / "signing.key"
    p.write_text(KEY.hex() + "\n")
    return p


def test_signed_vehicle(key_file):
    gcs_local, api_local = udp_port(), udp_port()
    fs_args = ["--api-port", str(udp_port()), "--gcs-port", str(udp_port()), "--api-local-port",
               str(api_local), "--gcs-local-port", str(gcs_local), "--signing-key", str(key_file)]
    gs_link = ["--connect", f"udpout:127.0.0.1:{gcs_local}", "--timeout", "8"]
    outputs = []
    with Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=False) as pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        good, wrong, unsigned = Client(api_local, KEY), Client(api_local, WRONG, sysid=246), \
            Client(api_local, sysid=247)
        try:
            # ready to arm (the estimator has samples); telemetry arrives signed
            good.heartbeat()
            end = time.monotonic() + 30
            ready, telemetry = False, []
            while not ready and time.monotonic() < end:
                got = good.frames(0.3)
                telemetry += got
                ready = any(m.get_type() == "SYS_STATUS" and
                            m.onboard_control_sensors_health & PREARM for m in got)
            assert ready, "vehicle not armable within 30 s"
            assert len(telemetry) > 20
            streams = {}
            for m in telemetry:
                buf = m.get_msgbuf()
                assert buf[2] & 1, f"{m.get_type()} not signed"
                assert signature_ok(buf, KEY), f"{m.get_type()}: bad signature"
                link_id, ts = buf[-13], int.from_bytes(bytes(buf[-12:-6]), "little")
                assert ts > streams.get(link_id, 0)  # strictly increasing per stream
                streams[link_id] = ts
            assert abs(ts / 1e5 + EPOCH_2015 - time.time()) < 5.0  # the wall clock

            # (1) unsigned ARM: no ACK, still disarmed (the unsigned HEARTBEAT is accepted)
            unsigned.heartbeat()
            unsigned.arm(True)
            assert unsigned.acks(1.0) == []
            assert not unsigned.armed()
            # (2) a wrong key: no ACK, still disarmed
            wrong.arm(True)
            assert wrong.acks(1.0) == []
            assert not good.armed()
            # (3) signed ARM: ACCEPTED; (4) replaying a captured DISARM does nothing
            disarm = good.arm(False)
            assert [a.result for a in good.acks(1.0)] == [M.MAV_RESULT_ACCEPTED]
            time.sleep(1.1)  # out of the duplicate-command window
            good.arm(True)
            assert [a.result for a in good.acks(1.0)] == [M.MAV_RESULT_ACCEPTED]
            assert good.armed()
            good.send_raw(disarm)
            assert good.acks(1.0) == []
            assert good.armed(), "a replayed DISARM disarmed the vehicle"

            # (5) groundstation with the key (file and passphrase), and without it
            r = gs("disarm", *gs_link, "--signing-key", key_file)
            outputs.append(r.stdout + r.stderr)
            assert r.returncode == 0, r.stderr
            assert "disarm: accepted" in r.stdout
            r = gs("status", *gs_link, "--signing-passphrase", PASSPHRASE)
            outputs.append(r.stdout + r.stderr)
            assert r.returncode == 0, r.stderr
            assert "disarmed" in r.stdout
            r = gs("arm", *gs_link)
            outputs.append(r.stdout + r.stderr)
            assert r.returncode == 1, r.stdout + r.stderr
            assert "no COMMAND_ACK" in r.stderr and "signing may be required" in r.stderr
            assert len(r.stderr.strip().splitlines()) == 1
            assert not good.armed()
            r = gs("arm", *gs_link, "--signing-key", key_file)
            outputs.append(r.stdout + r.stderr)
            assert r.returncode == 0, r.stderr
            assert good.armed()
            r = gs("disarm", *gs_link, "--signing-key", key_file)
            assert r.returncode == 0, r.stderr
        finally:
            for c in (good, wrong, unsigned):
                c.close()
        pair.fs.send_signal(signal.SIGINT)
        rc, out, err = pair.wait_flightstack(20)
    assert rc == 0, err[-2000:]
    summary = last_json(out)
    st = summary["signing"]
    print("vehicle signing counters:", st)
    assert st["enabled"] is True
    assert st["rejected_unsigned"] >= 4  # (1) and groundstation arm's 3 tries
    assert st["rejected_bad_signature"] >= 1
    assert st["rejected_replay"] >= 1
    assert st["accepted_signed"] >= 6 and st["accepted_unsigned"] >= 2
    assert "signing: accepted_signed" in err  # the exit log line
    # (7) the key never shows: not in the flight stack's output, not in the ground station's
    for text in [out, err, *outputs]:
        for secret in (KEY.hex(), KEY.hex().upper(), PASSPHRASE):
            assert secret not in text
    assert KEY.hex() not in json.dumps(summary)


def _run(argv, timeout=60):
    return subprocess.Popen([sys.executable, "-m", *argv], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))


def test_bad_key_files_exit_2(tmp_path):
    """(6) Missing, not hex, wrong length, or both options: one line, exit code 2."""
    cases = {"missing": None, "short": "ab" * 31, "long": "ab" * 33, "nothex": "zq" * 32}
    files = {}
    for name, content in cases.items():
        p = tmp_path / f"{name}.key"
        if content is not None:
            p.write_text(content)
        files[name] = p
    procs = []
    for name, p in files.items():
        procs.append((name, "flightstack", _run(["flightstack.cli", "start", "--no-zenoh",
                                                 "--signing-key", str(p)])))
        procs.append((name, "groundstation", _run(["groundstation.cli", "status",
                                                   "--signing-key", str(p)])))
    procs.append(("both", "groundstation", _run(["groundstation.cli", "arm", "--signing-key",
                                                 str(files["short"]), "--signing-passphrase",
                                                 "x"])))
    for name, prog, proc in procs:
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 2, (name, prog, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"{prog} "), (name, prog, err)
        assert "error:" in lines[0] and "sign" in lines[0]
        content = cases.get(name)
        if content:
            assert content[:10] not in err + out
