"""protocols.mavlink_enums: every member equals pymavlink's constant of the same name."""

import pytest

from protocols import mavlink as mav
from protocols.mavlink_enums import PYMAVLINK_PREFIX

M = mav.mavlink


@pytest.mark.parametrize("enum", list(PYMAVLINK_PREFIX), ids=lambda e: e.__name__)
def test_members_are_pymavlinks_values(enum):
    prefix = PYMAVLINK_PREFIX[enum]
    for member in enum:
        assert int(member) == getattr(M, prefix + member.name), member


@pytest.mark.parametrize("enum", [e for e in PYMAVLINK_PREFIX if e.__name__ != "MavCmd"],
                         ids=lambda e: e.__name__)
def test_enums_are_complete_but_for_the_end_marker(enum):
    """Every value of the MAVLink enum is here (MAV_CMD: only those handled)."""
    prefix = PYMAVLINK_PREFIX[enum]
    name = prefix.rstrip("_") if enum.__name__ != "MavMissionResult" else "MAV_MISSION_RESULT"
    values = {k: v.name for k, v in M.enums[name].items() if not v.name.endswith("_ENUM_END")}
    if enum.__name__ == "MavParamType":
        values = {k: n for k, n in values.items() if n in ("MAV_PARAM_TYPE_INT32",
                                                          "MAV_PARAM_TYPE_REAL32")}
    assert {int(m): prefix + m.name for m in enum} == values
