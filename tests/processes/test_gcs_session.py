"""The vehicle's wire behaviour against a recording (issue 16): bench.gcs_session's
scripted pymavlink session (parameters, missions, refusals, arm, takeoff, modes,
reposition, mission start, land) against the real processes, compared message by message,
time stamps aside, with ``tests/data/gcs_session.tlog`` (the answers in order, the state
sequences, the streams' rates and constant fields; bench.gcs_session's docstring).

A change of the wire on purpose (a new parameter, a new text, another answer) re-records
it: ``python -m bench.gcs_session record tests/data/gcs_session.tlog``, and the commit
says what changed (``python -m bench.gcs_session compare OLD NEW`` lists it).
"""

from pathlib import Path

from bench.gcs_session import compare, record

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "gcs_session.tlog"


def test_the_scripted_session_is_the_recorded_one(tmp_path):
    out = tmp_path / "session.tlog"
    record(out)
    diffs = [f"{name}: {detail}" for name, same, detail in compare(GOLDEN, out) if not same]
    assert not diffs, ("the wire differs from tests/data/gcs_session.tlog (re-record it only "
                       "for an intended change):\n" + "\n".join(diffs))
