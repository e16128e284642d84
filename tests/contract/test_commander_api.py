"""The commander's API (flightstack.commander_api.CommanderApi): the real commander and
the unit tests' fake implement every method the links call, with the same parameters,
and the links reach the commander only through it (no attribute probing)."""

import ast
import inspect
from pathlib import Path

import pytest

from flightstack.commander import Commander
from flightstack.commander_api import CommanderApi
from tests.unit.test_gcs import FakeCommander

ROOT = Path(__file__).resolve().parents[2]
API = [n for n, v in vars(CommanderApi).items() if callable(v) and not n.startswith("_")]


def _params(fn) -> list[tuple[str, object]]:
    return [(p.name, p.default) for p in inspect.signature(fn).parameters.values()]


@pytest.mark.parametrize("impl", [Commander, FakeCommander], ids=lambda c: c.__name__)
def test_implements_the_protocol_with_its_signatures(impl):
    assert len(API) >= 17
    for name in API:
        assert callable(getattr(impl, name, None)), name
        assert _params(getattr(impl, name)) == _params(getattr(CommanderApi, name)), name
    if impl is FakeCommander:
        assert isinstance(impl(), CommanderApi)


def test_the_links_do_not_probe_attributes():
    """No getattr / hasattr in flightstack/mavlink: the contracts are declared."""
    for path in sorted((ROOT / "flightstack" / "mavlink").glob("*.py")):
        tree = ast.parse(path.read_text())
        probes = [node.lineno for node in ast.walk(tree)
                  if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                  and node.func.id in ("getattr", "hasattr")]
        assert not probes, f"{path.name}: getattr/hasattr at lines {probes}"
