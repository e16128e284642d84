"""Every bad value in the parameter, airframe and simulator files gets a clear error
naming its field: each numeric field of each shipped file (each sensing profile's
too), pushed past its bound, set to the wrong type and removed, is refused with a
ConfigError naming the dotted key; through the CLIs, the same with exit code 2 and
one line."""

import dataclasses
import math
import subprocess
import sys
import tomllib

import pytest

from bench.sitl_pair import ROOT
from flightstack.params import DEFAULT_PARAMS, FlightParams
from protocols.schema import ConfigError, load_file
from sitl.airframe import DEFAULT_AIRFRAME, Airframe
from sitl.config import DEFAULT_SIM, SimParams

FILES = [(FlightParams, DEFAULT_PARAMS), (Airframe, DEFAULT_AIRFRAME), (SimParams, DEFAULT_SIM)]


def _resolve(cls, data):
    """(dotted key, metadata, type) of every field of ``cls`` in the file's ``data``; a
    table of named tables (dict[str, Dataclass], the sensing profiles) gives each of
    its entries' fields, and itself."""
    import typing

    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            for key, meta, k2 in _resolve(kind, data[f.name]):
                yield f"{f.name}.{key}", meta, k2
        elif typing.get_origin(kind) is dict:
            inner = typing.get_args(kind)[1]
            for name, entry in data[f.name].items():
                for key, meta, k2 in _resolve(inner, entry):
                    yield f"{f.name}.{name}.{key}", meta, k2
            yield f.name, f.metadata, kind
        else:
            yield f.name, f.metadata, kind


def _toml_text(data: dict) -> str:
    lines = []

    def emit(table, path):
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if path:
            lines.append(f"[{'.'.join(path)}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_val(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                emit(v, path + [k])

    emit(data, [])
    return "\n".join(lines) + "\n"


def _val(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace('"', '\\"') + '"'
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    return repr(v)


def _set(data, key, value):
    *path, last = key.split(".")
    d = data
    for p in path:
        d = d[p]
    if value is _DELETE:
        del d[last]
    else:
        d[last] = value


_DELETE = object()


def _cases():
    for cls, path in FILES:
        data = tomllib.loads(path.read_text())
        for key, meta, kind in _resolve(cls, data):
            lo, hi = meta.get("min"), meta.get("max")
            base = data
            for p in key.split("."):
                base = base[p]
            scalar = not isinstance(base, list)
            if scalar and kind in (int, float) and hi is not None:
                yield cls, path, key, (hi + 1 if kind is int else hi * 1.5 + 1.0), "bound"
            if scalar and kind in (int, float) and lo is not None:
                yield cls, path, key, (lo - 1 if kind is int else lo - abs(lo) - 1.0), "bound"
            if kind in (int, float):
                yield cls, path, key, "abc", "type"
            yield cls, path, key, _DELETE, "missing"


CASES = list(_cases())


@pytest.mark.parametrize("cls,path,key,value,what", CASES,
                         ids=[f"{p.name}:{k}:{w}" for _, p, k, _, w in CASES])
def test_every_bad_value_names_its_field(tmp_path, cls, path, key, value, what):
    data = tomllib.loads(path.read_text())
    _set(data, key, value)
    bad = tmp_path / path.name
    bad.write_text(_toml_text(data))
    with pytest.raises(ConfigError) as err:
        load_file(cls, bad)
    assert key.split(".")[-1] in str(err.value), str(err.value)


def test_the_rebuilt_files_load(tmp_path):
    """The test's own TOML writer gives back loadable files (the cases mean something)."""
    for cls, path in FILES:
        out = tmp_path / path.name
        out.write_text(_toml_text(tomllib.loads(path.read_text())))
        load_file(cls, out)


@pytest.mark.parametrize("argv_of,key", [
    (lambda f: ["flightstack.cli", "params", "--params", f], "vehicle.mass_kg"),
    (lambda f: ["flightstack.cli", "start", "--params", f, "--no-zenoh"], "vehicle.mass_kg"),
])
def test_the_cli_refuses_a_bad_parameter_file_with_exit_2(tmp_path, argv_of, key):
    data = tomllib.loads(DEFAULT_PARAMS.read_text())
    _set(data, key, -5.0)
    bad = tmp_path / "params.toml"
    bad.write_text(_toml_text(data))
    r = subprocess.run([sys.executable, "-m", *argv_of(str(bad))], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr


def test_sitl_refuses_a_bad_airframe_with_exit_2(tmp_path):
    data = tomllib.loads(DEFAULT_AIRFRAME.read_text())
    _set(data, "mass_kg", float("nan"))
    bad = tmp_path / "af.toml"
    bad.write_text(_toml_text(data))
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "start", "--airframe", str(bad),
                        "--no-zenoh", "--duration", "0.1"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "mass_kg" in r.stderr and len(r.stderr.strip().splitlines()) == 1



@pytest.mark.parametrize("key, value", [("sensing.profiles.paper.noise_scale", -2.0),
                                        ("sensing.profiles.mocap-120hz-10ms.latency_s", 0.003),
                                        ("sensing.profile", "no-such")])
def test_sitl_refuses_a_bad_sensing_profile_with_exit_2(tmp_path, key, value):
    data = tomllib.loads(DEFAULT_SIM.read_text())
    _set(data, key, value)
    bad = tmp_path / "sim.toml"
    bad.write_text(_toml_text(data))
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "start", "--sim-params", str(bad),
                        "--no-zenoh", "--duration", "0.1"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr, r.stderr
