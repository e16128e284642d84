"""``groundstation``: the operator's command line (commands arrive with the GCS link)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from protocols.cli import Parser


def main(argv: list[str] | None = None) -> int:
    try:
        v = version("dca-sitl")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        v = "source"
    p = Parser(prog="groundstation", description="Ground station for the DCA-NMPC stack.")
    p.add_argument("--version", action="version", version=f"groundstation {v}")
    p.parse_args(argv)
    p.print_help()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
