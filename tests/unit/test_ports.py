"""protocols.ports: the one scheme for the ports and system id of instance i."""

import pytest

from protocols import zenoh_link as zl
from protocols.ports import MAX_INSTANCE, ports


def test_instance_zero_is_px4_sitl():
    p = ports(0)
    assert (p.sysid, p.hil, p.gcs_remote, p.gcs_local, p.api_remote, p.api_local) == (
        1, 4560, 14550, 18570, 14540, 14580)
    assert (p.zenoh_sitl, p.zenoh_flightstack, p.zenoh_groundstation) == (7450, 7451, 7452)


def test_instance_i_adds_i_and_zenoh_matches():
    for i in (1, 7, MAX_INSTANCE):
        p, p0 = ports(i), ports(0)
        for name in ("sysid", "hil", "gcs_remote", "gcs_local", "api_remote", "api_local"):
            assert getattr(p, name) == getattr(p0, name) + i
        for role in zl.ROLES:
            assert p.zenoh(role) == zl.zenoh_port(role, i)
        assert zl.sysid_of(i) == p.sysid


@pytest.mark.parametrize("bad", [-1, MAX_INSTANCE + 1, True, 1.0, "0"])
def test_bad_instance_refused(bad):
    with pytest.raises(ValueError):
        ports(bad)
