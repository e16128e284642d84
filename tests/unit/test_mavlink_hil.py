import math
import socket

import numpy as np
import pytest

from protocols import frames as fr
from protocols import mavlink as mav

M = mav.mavlink
F32 = dict(rtol=1e-6, atol=1e-6)  # float32 on the wire


def _q(seed):
    q = np.random.default_rng(seed).standard_normal(4)
    return q / np.linalg.norm(q)


def _through(msg, chunk=None):
    """encode on one link, feed to another (optionally in chunks), return the one message."""
    tx, rx = mav.Link(1, 1), mav.Link(255, 190)
    data = tx.encode(msg)
    out = []
    if chunk is None:
        out = rx.feed(data)
    else:
        for i in range(0, len(data), chunk):
            out += rx.feed(data[i:i + chunk])
    assert len(out) == 1 and rx.bad_bytes == 0 and rx.bad_frames == 0
    m = out[0]
    assert m.get_srcSystem() == 1 and m.get_srcComponent() == 1
    assert m._header.mlen > 0 and data[0] == 0xFD  # MAVLink 2 framing
    return m


def test_module_is_mavlink2_common():
    assert M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS == 93
    assert M.PROTOCOL_MARKER_V2 == 0xFD
    assert mav.mavlink_module() is M


# --- HIL_SENSOR ---------------------------------------------------------------------------


def test_hil_sensor_round_trip_with_mag_and_baro():
    acc, gyr, q = np.array([0.3, -0.2, 9.7]), np.array([0.01, -0.5, 2.0]), _q(1)
    m = _through(mav.hil_sensor(123456, acc, gyr, q, 12.5), chunk=7)
    assert m.fields_updated == 7 | 56 | 448 | 6656
    # wire is FRD
    assert [m.xacc, m.yacc, m.zacc] == pytest.approx([0.3, 0.2, -9.7], rel=1e-6)
    s = mav.decode_hil_sensor(m)
    assert s.time_usec == 123456
    np.testing.assert_allclose(s.accel_B, acc, **F32)
    np.testing.assert_allclose(s.gyro_B, gyr, **F32)
    mag_enu = fr.ned_to_enu(mav.MAG_NED_GAUSS)
    np.testing.assert_allclose(s.mag_B, fr.quat_to_rot(q).T @ mag_enu, **F32)
    assert s.pressure_alt_m == pytest.approx(488.0 + 12.5)
    assert s.abs_pressure_hpa == pytest.approx(mav.isa_pressure_hpa(500.5), rel=1e-6)
    assert mav.isa_altitude_m(s.abs_pressure_hpa) == pytest.approx(500.5, abs=0.01)


def test_hil_sensor_imu_only_and_isa_reference_points():
    s = mav.decode_hil_sensor(_through(mav.hil_sensor(1, [0, 0, 9.81], [0, 0, 0])))
    assert s.fields_updated == 63 and s.mag_B is None and math.isnan(s.abs_pressure_hpa)
    assert mav.isa_pressure_hpa(0.0) == pytest.approx(1013.25)
    assert mav.isa_pressure_hpa(1000.0) == pytest.approx(898.75, abs=0.05)
    assert mav.isa_temperature_c(0.0) == pytest.approx(15.0)


def test_decode_hil_gyro_is_decode_hil_sensor_s_gyro_and_refuses_what_it_refuses():
    """The flight stack's trigger: the sample's time and gyro, on the fast wire layout
    and pymavlink's alike, bit for bit the full decoder's (and ODOMETRY's rates of the
    same gyro: the measurement's omega did not change when the trigger did)."""
    fast = mav.Link(255, 190, fast_ids=mav.FAST_IDS_HIL)
    for i in range(50):
        gyr = np.random.default_rng(i).standard_normal(3)
        msg = mav.hil_sensor(2000 * i, [0.1, 0.2, 9.8], gyr, _q(i), 1.0 + i)
        for m in (_through(msg), fast.feed(mav.Link(1, 1).encode(msg))[0]):
            t, w = mav.decode_hil_gyro(m)
            assert t == 2000 * i and type(w) is np.ndarray
            assert w.tolist() == mav.decode_hil_sensor(m).gyro_B.tolist()
        od = _through(mav.odometry(1, [0, 0, 1], _q(i), [0, 0, 0], gyr))
        assert mav.decode_odometry(od).omega_B.tolist() == w.tolist()
    no_gyro = mav.hil_sensor(1, [0, 0, 9.8], [0, 0, 0])
    no_gyro.fields_updated = mav.HIL_SENSOR_ACCEL
    with pytest.raises(mav.HilDecodeError, match="without the gyro"):
        mav.decode_hil_gyro(_through(no_gyro))
    for bad in (math.nan, 1e3):
        m = mav.hil_sensor(1, [0, 0, 9.8], [0, 0, 0])
        m.ygyro = bad
        with pytest.raises(mav.HilDecodeError, match="gyro"):
            mav.decode_hil_gyro(_through(m))
    with pytest.raises(mav.HilDecodeError):
        mav.decode_hil_gyro(_through(_odom_msg()))


def test_hil_sensor_of_the_magnetometer_and_barometer_only():
    """The simulator's second HIL_SENSOR of a sample: mag and baro bits only, the IMU
    fields absent (NaN when decoded), refused as a trigger."""
    q = _q(3)
    full = mav.decode_hil_sensor(_through(mav.hil_sensor(7, [0, 0, 9.8], [0, 0, 0], q, 3.0)))
    m = _through(mav.hil_sensor(7, None, None, q, 3.0))
    assert m.fields_updated == mav.HIL_SENSOR_MAG | mav.HIL_SENSOR_BARO
    s = mav.decode_hil_sensor(m)
    assert np.isnan(s.accel_B).all() and np.isnan(s.gyro_B).all()
    assert s.mag_B.tolist() == full.mag_B.tolist()
    assert (s.abs_pressure_hpa, s.pressure_alt_m, s.temperature_c) == (
        full.abs_pressure_hpa, full.pressure_alt_m, full.temperature_c)
    with pytest.raises(mav.HilDecodeError, match="without the gyro"):
        mav.decode_hil_gyro(m)


def test_mag_at_identity_is_the_earth_field_in_flu():
    s = mav.decode_hil_sensor(_through(mav.hil_sensor(1, [0, 0, 9.8], [0, 0, 0],
                                                      [1, 0, 0, 0], 0.0)))
    n, e, d = mav.MAG_NED_GAUSS  # facing east: forward = east, left = north, up = -down
    np.testing.assert_allclose(s.mag_B, [e, n, -d], **F32)


# --- ODOMETRY -----------------------------------------------------------------------------


@pytest.mark.parametrize("frame", ["body", "local"])
def test_odometry_round_trip(frame):
    p, q, v, w = np.array([1.5, -2.0, 3.25]), _q(2), np.array([0.7, -1.2, 0.3]), \
        np.array([0.1, -0.2, 0.3])
    m = _through(mav.odometry(42, p, q, v, w, velocity_frame=frame, pos_var_m2=1e-4))
    assert m.frame_id == M.MAV_FRAME_LOCAL_NED
    q_ned = fr.quat_enu_flu_to_ned_frd(q)
    if frame == "body":
        assert m.child_frame_id == M.MAV_FRAME_BODY_FRD
        v_wire = fr.quat_to_rot(q_ned).T @ fr.enu_to_ned(v)
    else:
        assert m.child_frame_id == M.MAV_FRAME_LOCAL_NED
        v_wire = fr.enu_to_ned(v)
    np.testing.assert_allclose([m.vx, m.vy, m.vz], v_wire, **F32)
    np.testing.assert_allclose([m.x, m.y, m.z], [-2.0, 1.5, -3.25], **F32)
    assert m.pose_covariance[0] == pytest.approx(1e-4) and math.isnan(m.velocity_covariance[0])
    t, p2, q2, v2, w2 = mav.decode_odometry(m)
    assert t == 42
    np.testing.assert_allclose(p2, p, **F32)
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-6
    np.testing.assert_allclose(v2, v, **F32)
    np.testing.assert_allclose(w2, w, **F32)


# --- HIL_STATE_QUATERNION -----------------------------------------------------------------


def test_hil_state_quaternion_round_trip_and_units():
    p, q, v, w = np.array([10.0, -20.0, 5.0]), _q(3), np.array([1.23, -4.56, 0.78]), \
        np.array([0.5, 0.0, -0.25])
    acc = np.array([0.0, 0.0, 9.80665])
    m = _through(mav.hil_state_quaternion(7, p, q, v, w, acc))
    assert (m.vx, m.vy, m.vz) == (-456, 123, -78)  # NED cm/s
    assert (m.xacc, m.yacc, m.zacc) == (0, 0, -1000)  # FRD mG
    lat, lon, alt = fr.local_to_geodetic(p)
    assert m.lat == round(lat * 1e7) and m.lon == round(lon * 1e7) and m.alt == 493000
    st = mav.decode_hil_state_quaternion(m)
    np.testing.assert_allclose(st.p_W, p, atol=0.012)  # 1e-7 deg ~ 1.1 cm
    np.testing.assert_allclose(st.v_W, v, atol=0.005)
    np.testing.assert_allclose(st.omega_B, w, **F32)
    np.testing.assert_allclose(st.accel_B, acc, atol=0.01)
    assert min(np.abs(st.q_WB - q).max(), np.abs(st.q_WB + q).max()) < 1e-6


def test_hil_state_quaternion_saturates_int16():
    m = _through(mav.hil_state_quaternion(7, [0, 0, 0], [1, 0, 0, 0], [400.0, -400.0, 0.0],
                                          [0, 0, 0], [0, 0, 1e4]))
    assert (m.vx, m.vy) == (-32767, 32767) and m.zacc == -32767
    assert m.true_airspeed == 56569  # |v| in cm/s


# --- HIL_ACTUATOR_CONTROLS ----------------------------------------------------------------


def test_actuators_round_trip_mode_and_flags():
    u = np.array([0.1, 0.25, 0.5, 0.999])
    m = _through(mav.hil_actuator_controls(5000, u, armed=True, lockstep=True), chunk=3)
    assert m.mode == 129 and m.flags == 1 and list(m.controls[4:]) == [0.0] * 12
    t, u2, armed = mav.decode_actuators(m)
    assert t == 5000 and armed and mav.is_lockstep(m)
    np.testing.assert_allclose(u2, u, **F32)
    m = _through(mav.hil_actuator_controls(5002, u, armed=False, lockstep=False))
    assert m.mode == 1 and m.flags == 0 and not mav.is_lockstep(m)
    t, u2, armed = mav.decode_actuators(m)
    assert not armed and u2.tolist() == [0.0] * 4  # PX4: all zero when disarmed


def test_actuators_are_clipped_to_unit_range():
    m = mav.hil_actuator_controls(1, [-0.2, 0.5, 1.3, 1.0], armed=True)
    assert list(m.controls[:4]) == [0.0, 0.5, 1.0, 1.0]


# --- decoder validation -------------------------------------------------------------------


def _odom_msg(**over):
    f = dict(time_usec=1, frame_id=M.MAV_FRAME_LOCAL_NED, child_frame_id=M.MAV_FRAME_BODY_FRD,
             x=0.0, y=0.0, z=0.0, q=[1.0, 0, 0, 0], vx=0.0, vy=0.0, vz=0.0, rollspeed=0.0,
             pitchspeed=0.0, yawspeed=0.0, pose_covariance=[math.nan] + [0.0] * 20,
             velocity_covariance=[math.nan] + [0.0] * 20)
    f.update(over)
    return M.MAVLink_odometry_message(**f)


@pytest.mark.parametrize("over", [
    dict(x=math.nan), dict(vy=math.inf), dict(z=1e7), dict(vx=1000.0), dict(yawspeed=500.0),
    dict(q=[0.5, 0, 0, 0]), dict(q=[math.nan, 0, 0, 0]), dict(frame_id=M.MAV_FRAME_GLOBAL),
    dict(child_frame_id=M.MAV_FRAME_GLOBAL),
])
def test_decode_odometry_rejects_bad_values(over):
    m = _through(_odom_msg(**over))  # also: survives the wire
    with pytest.raises(mav.HilDecodeError):
        mav.decode_odometry(m)


def test_decoders_reject_wrong_types_and_bad_values():
    odom = _odom_msg()
    for dec in (mav.decode_hil_sensor, mav.decode_actuators, mav.decode_hil_state_quaternion):
        with pytest.raises(mav.HilDecodeError):
            dec(odom)
    with pytest.raises(mav.HilDecodeError):
        mav.decode_odometry("not a message")
    bad_u = M.MAVLink_hil_actuator_controls_message(1, [math.nan] + [0.0] * 15, 129, 1)
    with pytest.raises(mav.HilDecodeError):
        mav.decode_actuators(bad_u)
    big_u = M.MAVLink_hil_actuator_controls_message(1, [2.0] + [0.0] * 15, 129, 1)
    with pytest.raises(mav.HilDecodeError):
        mav.decode_actuators(big_u)
    bad_imu = mav.hil_sensor(1, [0, 0, 9.8], [0, 0, 0])
    bad_imu.xgyro = math.nan
    with pytest.raises(mav.HilDecodeError):
        mav.decode_hil_sensor(_through(bad_imu))
    assert issubclass(mav.HilDecodeError, ValueError)


def test_encoders_reject_bad_input():
    with pytest.raises(ValueError):
        mav.hil_sensor(1, [0, 0, math.nan], [0, 0, 0])
    with pytest.raises(ValueError):
        mav.odometry(1, [0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError):
        mav.hil_actuator_controls(-1, [0, 0, 0, 0], True)
    with pytest.raises(ValueError):
        mav.odometry(1, [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], velocity_frame="x")


# --- the framer: garbage, truncation, corruption ------------------------------------------


def _frames(n=20):
    tx = mav.Link(1, 1)
    msgs = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            msgs.append(mav.hil_sensor(i, [0, 0, 9.8], [0.1, 0, 0], [1, 0, 0, 0], 1.0))
        elif kind == 1:
            msgs.append(mav.odometry(i, [1, 2, 3], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0]))
        elif kind == 2:
            msgs.append(mav.hil_state_quaternion(i, [1, 2, 3], [1, 0, 0, 0], [0, 0, 0],
                                                 [0, 0, 0]))
        else:
            msgs.append(mav.hil_actuator_controls(i, [0.5] * 4, True))
    return [tx.encode(m) for m in msgs]


def _feed_chunked(link, data, rng):
    out, i = [], 0
    while i < len(data):
        k = int(rng.integers(1, 64))
        out += link.feed(data[i:i + k])
        i += k
    return out


def test_random_garbage_never_raises_and_is_counted():
    rng = np.random.default_rng(10)
    rx = mav.Link(2, 2)
    for _ in range(50):
        junk = rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8).tobytes()
        assert _feed_chunked(rx, junk, rng) == []
    # garbage rich in start markers
    junk = bytes(rng.choice([0xFD, 0xFE, 0x00, 0x6B, 0xFF], 5000))
    assert _feed_chunked(rx, junk, rng) == []
    assert rx.bad_bytes > 0 and rx.frames_ok == 0
    # after all that, a valid frame still decodes (any half-parsed garbage gets resolved)
    good = _frames(1)[0]
    out = rx.feed(good)
    assert [m.get_type() for m in out] == ["HIL_SENSOR"]


def test_valid_frames_survive_interleaved_garbage_truncation_and_corruption():
    rng = np.random.default_rng(11)
    good = _frames(40)
    stream = bytearray()
    n_corrupt = 0
    for i, f in enumerate(good):
        stream += rng.integers(0, 256, int(rng.integers(0, 30)), dtype=np.uint8).tobytes()
        if i % 5 == 2:  # a truncated frame (start marker, header, half a body)
            stream += f[: len(f) // 2]
        if i % 7 == 3:  # a corrupted copy (one payload byte flipped: bad CRC)
            bad = bytearray(f)
            bad[12] ^= 0x55
            stream += bad
            n_corrupt += 1
        stream += f
    rx = mav.Link(2, 2)
    out = _feed_chunked(rx, bytes(stream), rng)
    assert [m.time_usec for m in out] == list(range(40))
    assert rx.bad_frames >= n_corrupt and rx.bad_bytes > 0
    assert rx.frames_ok == 40


def test_truncated_frame_followed_by_a_valid_one_does_not_stall():
    # Lockstep: after a truncated frame the peer sends exactly one more frame and waits.
    a, b = _frames(2)
    rx = mav.Link(2, 2)
    out = rx.feed(a[:20] + b)  # the first header claims more bytes than will ever come
    assert [m.time_usec for m in out] == [1]
    assert rx.bad_frames == 1


def test_partial_frame_waits_for_the_rest():
    (a,) = _frames(1)
    rx = mav.Link(2, 2)
    assert rx.feed(a[:5]) == [] and rx.feed(a[5:-1]) == []
    assert rx.pending_bytes == len(a) - 1
    assert len(rx.feed(a[-1:])) == 1 and rx.bad_bytes == 0 and rx.pending_bytes == 0


def test_unknown_message_ids_are_rejected():
    (a,) = _frames(1)
    bad = bytearray(a)
    bad[7:10] = (0xABCDEF).to_bytes(3, "little")
    rx = mav.Link(2, 2)
    assert rx.feed(bytes(bad) + a)[0].time_usec == 0
    assert rx.bad_frames == 1


def test_link_over_a_socket_pair():
    s1, s2 = socket.socketpair()
    try:
        s2.settimeout(1.0)
        tx, rx = mav.Link(1, 1, s1), mav.Link(1, 51, s2)
        for i in range(5):
            tx.send(mav.hil_actuator_controls(i, [0.1, 0.2, 0.3, 0.4], True))
        got = []
        while len(got) < 5:
            got += rx.receive()
        assert [m.time_usec for m in got] == list(range(5))
        assert [m.get_seq() for m in got] == list(range(5))
        s1.close()
        with pytest.raises(ConnectionError):
            rx.receive()
    finally:
        s1.close()
        s2.close()
