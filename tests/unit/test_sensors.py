import numpy as np
import pytest

from protocols.rotation import quat_exp, quat_log, quat_mul, quat_to_rot
from sitl.airframe import load_airframe
from sitl.config import load_sim_params
from sitl.scenario import Scenario
from sitl.sensors import Sensors
from sitl.sim import Simulation

SP = load_sim_params()
S = SP.sensors
G0 = 9.80665


def _samples(n, seed=7):
    sens = Sensors(S, seed)
    q = quat_exp(np.array([0.3, -0.2, 1.0]))
    out = [sens.sample(0.0, np.array([1.0, 2.0, 3.0]), q, np.array([0.5, 0, 0]),
                       np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 0.0]), G0)
           for _ in range(n)]
    return q, out


def test_noise_has_the_configured_mean_and_covariance():
    n = 20000
    q, out = _samples(n)
    for name, truth, sigma in [
        ("p_W", [1.0, 2.0, 3.0], S.sigma_p_m),
        ("v_W", [0.5, 0, 0], S.sigma_v_m_s),
        ("omega_B", [0.1, 0.2, 0.3], S.sigma_omega_rad_s),
    ]:
        e = np.array([getattr(s, name) for s in out]) - truth
        assert np.abs(e.mean(axis=0)).max() < 5 * sigma / np.sqrt(n), name
        cov = np.cov(e.T)
        assert np.diag(cov) == pytest.approx(np.full(3, sigma**2), rel=0.05), name
        off = cov - np.diag(np.diag(cov))
        assert np.abs(off).max() < 0.05 * sigma**2, name
    # Attitude: Log(q^-1 ⊗ q_meas) ~ N(0, sigma_theta^2 I).
    q_inv = q * np.array([1, -1, -1, -1])
    d = np.array([quat_log(quat_mul(q_inv, s.q_WB)) for s in out])
    assert np.abs(d.mean(axis=0)).max() < 5 * S.sigma_theta_rad / np.sqrt(n)
    assert np.diag(np.cov(d.T)) == pytest.approx(np.full(3, S.sigma_theta_rad**2), rel=0.05)
    assert all(abs(np.linalg.norm(s.q_WB) - 1) < 1e-12 for s in out[:100])


def test_accelerometer_reads_specific_force():
    # With zero acceleration the accelerometer reads -g in body axes: R^T [0, 0, g].
    q, out = _samples(5000)
    acc = np.array([s.accel_B for s in out]).mean(axis=0)
    assert acc == pytest.approx(quat_to_rot(q).T @ np.array([0, 0, G0]), abs=0.005)


def _run(seed):
    af = load_airframe()
    sim = Simulation(af, SP, Scenario.from_defaults("static", SP.scenario, seed=seed))
    u = np.full(4, af.mass_kg * G0 / 4)
    xs = []
    for _ in range(1600):  # through the impact at 3 s
        sim.advance(u)
        s = sim.sample()
        xs.append(np.concatenate([s.p_W, s.q_WB, s.v_W, s.omega_B, s.accel_B]))
    return np.array(xs)


def test_same_seed_gives_identical_samples():
    a, b, c = _run(11), _run(11), _run(12)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def _reference_sample(n, t, p, q, v, w, a, g):
    """The sensor model with numpy (the float code's oracle), from 15 normals n."""
    q_m = quat_mul(q, quat_exp(S.sigma_theta_rad * n[6:9]))
    f_B = quat_to_rot(q).T @ (a - np.array([0.0, 0.0, -g]))
    return np.concatenate([p + S.sigma_p_m * n[0:3], q_m / np.linalg.norm(q_m),
                           v + S.sigma_v_m_s * n[3:6], w + S.sigma_omega_rad_s * n[9:12],
                           f_B + S.sigma_accel_m_s2 * n[12:15]])


def test_samples_match_the_numpy_model_on_the_15_at_a_time_stream():
    # The noise is drawn in blocks; the stream must be the one 15-at-a-time draws give,
    # across block boundaries, and the float arithmetic must be the numpy model's.
    sens, ref_rng, r = Sensors(S, 11), np.random.default_rng(11), np.random.default_rng(2)
    worst = 0.0
    for i in range(1300):  # > 2 blocks
        q = r.standard_normal(4)
        q /= np.linalg.norm(q)
        p, v, w, a = (r.standard_normal(3) for _ in range(4))
        s = sens.sample(i * 0.002, p, q, v, w, a, G0)
        got = np.concatenate([s.p_W, s.q_WB, s.v_W, s.omega_B, s.accel_B])
        want = _reference_sample(ref_rng.standard_normal(15), i * 0.002, p, q, v, w, a, G0)
        worst = max(worst, float(np.abs(got - want).max()))
    assert worst < 1e-12


def test_sample_lists_is_sample_without_the_arrays():
    a, b = Sensors(S, 4), Sensors(S, 4)
    q = quat_exp(np.array([0.1, 0.2, -0.3]))
    for _ in range(600):
        x = (np.array([1.0, 2.0, 3.0]), q, np.array([0.5, 0, 0]), np.array([0.1, 0.2, 0.3]),
             np.array([0.0, 0.3, 0.0]))
        s = a.sample(0.0, *x, G0)
        lists = b.sample_lists(*x, G0)
        for arr, lst in zip((s.p_W, s.q_WB, s.v_W, s.omega_B, s.accel_B), lists, strict=True):
            assert arr.tolist() == lst
