"""DCA-NMPC in the in-process closed loop: the acceptance figures of issue 3.

Each run is the paper's 10 s scenario on the X650 airframe with sensor noise.
"""

import pytest

from bench.closed_loop import run


def test_hover_without_payload_holds_position_within_1_cm_rms():
    r = run("dca", "static", payload=False, seed=1)
    assert not r["failed"]
    assert r["rms_p_cm"] < 1.0, r


def test_static_impact_recovers_with_the_papers_mae_v():
    r = run("dca", "static", mass_kg=0.5, height_m=0.8, seed=1)
    assert not r["failed"], r["fail_reason"]
    assert r["mae_v_cm_s"] <= 16.6, r
    assert r["k_t_final"] == pytest.approx(r["k_t_ideal"], rel=0.10), r


def test_circle_without_payload_tracks_within_2_5_cm():
    r = run("dca", "dynamic", payload=False, seed=1)
    assert not r["failed"]
    assert r["mae_p_cm"] < 2.5, r


def test_circle_with_impact_stays_within_the_papers_mae_p():
    r = run("dca", "dynamic", mass_kg=0.5, height_m=0.8, seed=1)
    assert not r["failed"], r["fail_reason"]
    assert r["mae_p_cm"] <= 9.0, r
