import dataclasses
import math
import struct
import threading
from dataclasses import dataclass

import numpy as np
import pytest

from flightstack.param_store import (
    ParamStore,
    float32_decimal,
    int_from_wire,
    int_to_wire,
    mavlink_name,
)
from flightstack.params import load_params
from protocols.mavlink_enums import MavParamType
from protocols.schema import ConfigError, param


@pytest.fixture(scope="module")
def flight_params():
    return load_params()


@pytest.fixture
def store(flight_params):
    return ParamStore(flight_params)


def _expected_count(params) -> int:
    n = 0
    for sec_f in dataclasses.fields(params):
        sec = getattr(params, sec_f.name)
        for f in dataclasses.fields(sec):
            v = getattr(sec, f.name)
            if isinstance(v, (bool, int, float)):
                n += 1
            elif isinstance(v, tuple) and v and isinstance(v[0], (int, float)):
                n += len(v)
    return n


# --- naming -------------------------------------------------------------------------------


def test_every_numeric_value_has_one_unique_short_upper_case_name(store, flight_params):
    names = store.names()
    assert len(names) == store.count == _expected_count(flight_params)
    assert len(set(names)) == len(names)
    for name in names:
        assert 0 < len(name) <= 16 and name == name.upper() and name.isascii(), name
    for i, info in enumerate(store.infos()):
        assert info.index == i and store.index(info.name) == i and store.at(i) is info
    # strings and matrices have no float mapping
    assert "nmpc.qp_solver" in store.skipped and "vehicle.J_B_kgm2" in store.skipped


@pytest.mark.parametrize("name, key", [
    ("VEH_MASS", "vehicle.mass_kg"),  # unit token [kg] dropped
    ("VEH_G", "vehicle.g_m_s2"),  # [m/s^2]
    ("NMPC_HORIZON", "nmpc.horizon_s"),
    ("NMPC_NODES", "nmpc.nodes"),
    ("NMPC_Q_P0", "nmpc.Q_p[0]"),
    ("NMPC_Q_P2", "nmpc.Q_p[2]"),
    ("NMPC_T_MAX", "nmpc.T_max_N"),
    ("NMPC_OM_C_MAX2", "nmpc.omega_c_max[2]"),  # too long: OMEGA -> OM
    ("NMPC_CLD_ST_IT", "nmpc.cold_start_iterations"),
    ("TM_GAMMA_T", "thrust_mrac.Gamma_t"),
    ("RM_GAMMA_OMEGA7", "rate_mrac.Gamma_omega[7]"),
    ("ALLOC_Q_F3", "allocation.Q_f[3]"),
    ("CASC_NMPC_RATE", "cascade.nmpc_rate_hz"),
    ("L1_W_CO_TORQUE2", "l1.w_co_torque[2]"),
    ("NR_K_S0", "nmrac.K_s[0]"),  # "s" is not K_s's unit (N m s): kept
    ("NR_COS_PITCH_MIN", "nmrac.cos_pitch_min"),
])
def test_naming_examples(store, name, key):
    assert store.info(name).key == key


def test_px4_section_uses_field_names_and_unknown_sections_get_4_letters():
    @dataclass(frozen=True)
    class Cmd:
        mis_takeoff_alt: float = param(unit="m", min=0.0, max=80.0, doc="takeoff altitude")
        com_dl_loss_t: int = param(unit="s", min=5, max=300, doc="link loss")
        nav_acc_rad: tuple[float, ...] = param(unit="m", length=2, doc="acceptance radii")

    @dataclass(frozen=True)
    class Odd:
        gain_s: float = param(unit="s", doc="a time")

    @dataclass(frozen=True)
    class P:
        commander: Cmd
        my_block: Odd

    s = ParamStore(P(Cmd(2.5, 10, (0.5, 1.0)), Odd(0.1)))
    assert s.names() == ["MIS_TAKEOFF_ALT", "COM_DL_LOSS_T", "NAV_ACC_RAD0", "NAV_ACC_RAD1",
                         "MYBL_GAIN"]
    assert s.info("COM_DL_LOSS_T").mav_type == MavParamType.INT32
    assert s.set("MIS_TAKEOFF_ALT", 3.0)[0] and s.current().commander.mis_takeoff_alt == 3.0


def test_collisions_and_long_names_are_refused_at_construction():
    @dataclass(frozen=True)
    class Clash:
        a_b: float = param(unit="", doc="")
        A_b: float = param(unit="", doc="")

    @dataclass(frozen=True)
    class Long:
        a_name_way_too_long: float = param(unit="", doc="")

    @dataclass(frozen=True)
    class P1:
        commander: Clash

    @dataclass(frozen=True)
    class P2:
        commander: Long

    with pytest.raises(AssertionError, match="collides"):
        ParamStore(P1(Clash(1.0, 2.0)))
    with pytest.raises(AssertionError, match="longer"):
        ParamStore(P2(Long(1.0)))
    assert mavlink_name("nmpc", "omega_c_max", "rad/s", 0) == "NMPC_OM_C_MAX0"


# --- get / set ----------------------------------------------------------------------------


def test_get_matches_the_schema(store, flight_params):
    assert store.get("VEH_MASS") == flight_params.vehicle.mass_kg
    assert store.get("NMPC_Q_P2") == flight_params.nmpc.Q_p[2]
    assert store.get("NMPC_CODEGEN") == float(flight_params.nmpc.codegen)
    with pytest.raises(KeyError):
        store.get("NO_SUCH_PARAM")


def test_set_in_range_builds_new_validated_params(store, flight_params):
    v0 = store.version
    ok, old, reason = store.set("VEH_MASS", 2.2)
    assert (ok, old, reason) == (True, flight_params.vehicle.mass_kg, "")
    cur = store.current()
    assert cur.vehicle.mass_kg == 2.2 and cur is not flight_params
    assert flight_params.vehicle.mass_kg == 1.9  # the original is untouched (frozen)
    assert cur.vehicle.G.shape == (4, 4)  # derived values are recomputed on the new object
    assert store.version == v0 + 1
    ok, old, _ = store.set("NMPC_Q_P1", 150.0)  # one vector element
    assert ok and old == 200.0 and store.current().nmpc.Q_p == (200.0, 150.0, 500.0)
    assert store.set("VEH_MASS", 2.2)[0] and store.version == v0 + 2  # no change, no new version


@pytest.mark.parametrize("name, value, why", [
    ("VEH_MASS", 100.0, "above the maximum 50"),
    ("VEH_MASS", 0.0, "below the minimum 0.05"),
    ("VEH_MASS", math.nan, "finite"),
    ("TM_K_T_INIT", 5.0, "k_t_init"),  # in its own bounds, refused by validate()
    ("VEH_F_MIN", 20.0, "f_min_N"),  # validate(): f_min < f_max
    ("NMPC_CLD_ST_IT", 2.5, "integer"),
    ("NMPC_NODES", 30, "restart"),  # controller structure: read-only at run time
    ("CASC_INNER_RATE", 400.0, "restart"),
])
def test_set_refused_keeps_the_old_value(store, name, value, why):
    before = store.current()
    ok, old, reason = store.set(name, value)
    assert not ok and why in reason, reason
    assert old == store.get(name) and store.current() is before


def test_structure_params_can_be_set_before_run_time(store):
    ok, old, _ = store.set("NMPC_NODES", 30, at_runtime=False)
    assert ok and old == 20 and store.current().nmpc.nodes == 30
    assert isinstance(store.current().nmpc.nodes, int)
    assert store.set("NMPC_CODEGEN", 0, at_runtime=False)[0]
    assert store.current().nmpc.codegen is False
    assert not store.set("NMPC_CODEGEN", 2, at_runtime=False)[0]


def test_unknown_name():
    s = ParamStore(load_params())
    assert s.set("NOPE", 1.0) == (False, None, "unknown parameter NOPE")
    assert s.find("nope") is None and s.find("veh_mass") is None  # exact, as PX4


def test_concurrent_sets_are_all_applied(store):
    def worker(i):
        for _ in range(50):
            assert store.set(f"NMPC_Q_V{i}", 1.0 + i)[0]
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert store.current().nmpc.Q_v == (1.0, 2.0, 3.0)


# --- wire encoding ------------------------------------------------------------------------


def test_types_and_bytewise_int_encoding(store):
    value, ptype = store.to_wire("VEH_MASS")
    assert ptype == MavParamType.REAL32 and value == pytest.approx(1.9)
    value, ptype = store.to_wire("NMPC_NODES")
    assert ptype == MavParamType.INT32
    assert struct.pack("<f", value) == struct.pack("<i", 20)  # the int's bytes, not 20.0
    assert store.to_wire("NMPC_CODEGEN")[1] == MavParamType.INT32
    assert int_from_wire(store.to_wire("NMPC_CODEGEN")[0]) == 1
    for v in (0, 1, 20, 300, -1, -1000, 2**31 - 1):
        assert int_from_wire(int_to_wire(v)) == v
    # through a float32 field as pymavlink packs it
    f32 = struct.unpack("<f", struct.pack("<f", int_to_wire(-7)))[0]
    assert store.from_wire("NMPC_CLD_ST_IT", f32, MavParamType.INT32) == -7.0


def test_float32_values_from_the_wire_become_their_short_decimal(store):
    f32 = float(np.float32(0.28))
    assert f32 != 0.28 and float32_decimal(f32) == 0.28
    assert store.from_wire("NMPC_R_T", f32, MavParamType.REAL32) == 0.28
    # a client's float32 "max" is accepted at the bound
    f32max = float(np.float32(0.2))
    assert f32max > 0.2
    assert store.set("VEH_C_TAU", store.from_wire("VEH_C_TAU", f32max,
                                                  MavParamType.REAL32))[0]
    with pytest.raises(ValueError):
        store.from_wire("VEH_MASS", 1.0, 10)  # REAL64 is not supported


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_names_match_exactly(store):
    assert store.find("MIS_TAKEOFF_ALT") is not None
    assert store.find("mis_takeoff_alt") is None
