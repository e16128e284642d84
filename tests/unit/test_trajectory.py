"""Flat-output references for the NMPC (flightstack/trajectory.py)."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.trajectory import Circle, Hover, initial_state, reference_thrust, window
from protocols.rotation import quat_mul, quat_to_rot

M, G = 1.9, 9.80665
G_W = np.array([0.0, 0.0, -G])


def _body_rate_fd(q_prev, q_next, h):
    """omega_B from q' = 1/2 q (x) [0, omega] (eq. 2), central difference over 2h."""
    dq = quat_mul(q_prev * np.array([1, -1, -1, -1]), q_next)  # q_prev^-1 (x) q_next
    dq = dq if dq[0] >= 0 else -dq
    vn = np.linalg.norm(dq[1:])
    angle = 2.0 * np.arctan2(vn, dq[0])
    return (angle * dq[1:] / vn if vn > 0 else np.zeros(3)) / (2 * h)


CIRCLES = [
    Circle([0.0, 0.0, 1.5], radius=2.0, speed=1.5),  # the paper's dynamic scenario
    Circle([1.0, -2.0, 3.0], radius=1.0, speed=2.5, yaw=2.5, phase0=0.7, ccw=False),
]


@pytest.mark.parametrize("circ", CIRCLES)
def test_circle_reference_satisfies_the_nmpc_model(circ):
    h = 1e-4
    for t0 in (0.0, 1.3, 7.9):
        ref = window(circ, t0, 0.05, 20, M, G)
        x, u = ref.x_ref, ref.u_ref
        assert x.shape == (21, 13) and u.shape == (20, 4)
        for k in range(21):
            t = t0 + 0.05 * k
            q, v, w = x[k, 3:7], x[k, 7:10], x[k, 10:]
            assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
            pm, pp = circ.state(t - h)[0], circ.state(t + h)[0]
            np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=1e-6)  # p' = v
            vm, vp = circ.state(t - h)[1], circ.state(t + h)[1]
            a_fd = (vp - vm) / (2 * h)
            T = u[min(k, 19), 0]
            z_B = quat_to_rot(q)[:, 2]
            np.testing.assert_allclose(T * z_B / M + G_W, a_fd, atol=1e-6)  # eq. 3
            # heading (Mellinger & Kumar): y_B orthogonal to x_C = [cos yaw, sin yaw, 0]
            R = quat_to_rot(q)
            x_C = np.array([np.cos(circ.yaw), np.sin(circ.yaw), 0.0])
            assert R[:, 1] @ x_C == pytest.approx(0.0, abs=1e-12)
            assert R[:, 0] @ x_C > 0.5
            # omega_B (all three axes, incl. omega_z at constant yaw) vs the attitude's derivative
            xm = window(circ, t - h, h, 1, M, G).x_ref
            xp = window(circ, t + h, h, 1, M, G).x_ref
            np.testing.assert_allclose(_body_rate_fd(xm[0, 3:7], xp[0, 3:7], h), w, atol=1e-6)
        np.testing.assert_allclose(u[:, 1:], x[:20, 10:])
        assert np.all((x[1:, 3:7] * x[:-1, 3:7]).sum(axis=1) > 0)  # sign-continuous
        speed = np.linalg.norm(x[:, 7:10], axis=1)
        np.testing.assert_allclose(speed, circ.speed)
        dist = np.linalg.norm(x[:, :2] - circ.center_W[:2], axis=1)
        np.testing.assert_allclose(dist, circ.radius)


def test_paper_circle_numbers():
    circ = CIRCLES[0]
    a = circ.state(3.2)[2]
    assert np.linalg.norm(a) == pytest.approx(1.125)  # 1.5^2 / 2
    assert reference_thrust(circ, M, G) == pytest.approx(M * np.hypot(G, 1.125))
    # the body rate is not zero: the tilted thrust axis turns once per lap
    w = initial_state(circ, M, G)[10:]
    assert np.linalg.norm(w[:2]) == pytest.approx(0.75 * np.arctan2(1.125, G), rel=1e-2)


def test_initial_state_starts_on_the_trajectory():
    circ = CIRCLES[1]
    x0 = initial_state(circ, M, G)
    np.testing.assert_allclose(x0, window(circ, 0.0, 0.05, 20, M, G).x_ref[0])
    p, v, _, _ = circ.state(0.0)
    np.testing.assert_allclose(x0[:3], p)
    np.testing.assert_allclose(x0[7:10], v)


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.9])
def test_hover_reference(yaw):
    hover = Hover([1.0, 2.0, 3.0], yaw=yaw)
    ref = window(hover, 5.0, 0.05, 20, M, G)
    np.testing.assert_allclose(ref.u_ref[:, 0], M * G)
    np.testing.assert_allclose(ref.u_ref[:, 1:], 0.0, atol=1e-15)
    np.testing.assert_allclose(ref.x_ref[:, :3], np.tile([1.0, 2.0, 3.0], (21, 1)))
    np.testing.assert_allclose(ref.x_ref[:, 7:], 0.0, atol=1e-15)
    q_expected = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    np.testing.assert_allclose(ref.x_ref[:, 3:7], np.tile(q_expected, (21, 1)), atol=1e-12)
    assert ref.t0 == 5.0 and ref.dt == 0.05
    if yaw == 0.0:
        np.testing.assert_array_equal(ref.x_ref[0, 3:7], [1.0, 0.0, 0.0, 0.0])
