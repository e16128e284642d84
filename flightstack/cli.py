"""``flightstack``: the autopilot's command line."""

from __future__ import annotations

import dataclasses
import json
import sys

from protocols.cli import Parser, fail
from protocols.schema import ConfigError

from .params import load_params


def _param_rows(obj, prefix=""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _param_rows(value, f"{prefix}{f.name}.")
        else:
            m = f.metadata
            yield {"name": prefix + f.name, "value": value, "unit": m.get("unit", ""),
                   "min": m.get("min"), "max": m.get("max"), "doc": m.get("doc", "")}


def main(argv: list[str] | None = None) -> int:
    p = Parser(prog="flightstack", description="DCA-NMPC autopilot.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=Parser)
    pa = sub.add_parser("params", help="validate a parameter file and list every parameter")
    pa.add_argument("--params", default=None, help="parameter TOML (default: the shipped one)")
    pa.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.cmd == "params":
        try:
            params = load_params(args.params)
        except ConfigError as exc:
            fail("flightstack params", str(exc))
        rows = list(_param_rows(params))
        if args.json:
            json.dump(rows, sys.stdout, indent=1)
            sys.stdout.write("\n")
        else:
            for r in rows:
                print(f"{r['name']:<28} {str(r['value']):<40} {r['unit']:<10} {r['doc']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
