"""``sitl``: the simulated vehicle's command line."""

from __future__ import annotations

import json
import sys

import numpy as np

from protocols.cli import Parser, fail, nonnegative_float, point2, positive_float
from protocols.schema import ConfigError

from .airframe import load_airframe
from .payload import attached, impact, impact_speed
from .scenario import PayloadDrop


def _impact_report(args) -> dict:
    try:
        af = load_airframe(args.airframe)
    except ConfigError as exc:
        fail("sitl impact", str(exc))
    drop = PayloadDrop(args.mass, args.height, 0.0, args.point)
    try:
        drop.check(af.cylinder_radius_m)
    except ValueError as exc:
        fail("sitl impact", str(exc))
    g = 9.80665
    r_BP = np.array([args.point[0], args.point[1], 0.0])
    q = np.array([1.0, 0.0, 0.0, 0.0])
    v_P = np.array([0.0, 0.0, -impact_speed(args.height, g)])
    res = impact(af.mass_kg, af.J_B, args.mass, r_BP, q, np.zeros(3), np.zeros(3), v_P)
    mp = attached(af.mass_kg, af.J_B, args.mass, r_BP)
    return {
        "airframe": af.to_json(),
        "payload_mass_kg": args.mass,
        "drop_height_m": args.height,
        "impact_point_B_m": list(args.point),
        "impact_speed_m_s": float(-v_P[2]),
        "impulse_Ns": res.impulse_Ns,
        "dv_W_m_s": res.dv_W.tolist(),
        "domega_B_rad_s": res.domega_B.tolist(),
        "payload_v_after_W_m_s": res.v_P_after_W.tolist(),
        "mass_total_kg": mp.mass_kg,
        "J_S_kgm2": mp.J_S_B.tolist(),
        "r_BM_m": mp.r_BM_B.tolist(),
        "tau_CoM_B_Nm": mp.tau_com_B(q, g).tolist(),
    }


def _print_impact(r: dict) -> None:
    def vec(v):
        return "[" + ", ".join(f"{x:+.4f}" for x in v) + "]"

    print(f"airframe          {r['airframe']['name']} ({r['airframe']['mass_kg']} kg)")
    print(f"payload           {r['payload_mass_kg']} kg from {r['drop_height_m']} m "
          f"at {vec(r['impact_point_B_m'])} m")
    print(f"impact speed      {r['impact_speed_m_s']:.4f} m/s")
    print(f"impulse I         {r['impulse_Ns']:.4f} N s")
    print(f"dv_W              {vec(r['dv_W_m_s'])} m/s")
    print(f"domega_B          {vec(r['domega_B_rad_s'])} rad/s "
          f"(|.| = {np.linalg.norm(r['domega_B_rad_s']):.3f})")
    print(f"mass after        {r['mass_total_kg']:.4f} kg")
    print(f"r_BM              {vec(r['r_BM_m'])} m")
    print(f"tau_CoM_B (level) {vec(r['tau_CoM_B_Nm'])} N m")
    print("J_S               " + "\n                  ".join(vec(row) for row in r["J_S_kgm2"]))


def main(argv: list[str] | None = None) -> int:
    p = Parser(prog="sitl", description="Simulated quadrotor for the DCA-NMPC flight stack.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=Parser)
    im = sub.add_parser("impact", help="effect of one payload drop on the hovering vehicle")
    im.add_argument("--mass", type=positive_float, required=True, help="payload mass, kg")
    im.add_argument("--height", type=nonnegative_float, required=True, help="drop height, m")
    im.add_argument("--point", type=point2, default=(0.2, 0.2),
                    help="impact point X,Y in the body x-y plane, m (default 0.2,0.2)")
    im.add_argument("--airframe", default=None, help="airframe TOML file (default: X650)")
    im.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = p.parse_args(argv)
    if args.cmd == "impact":
        report = _impact_report(args)
        if args.json:
            json.dump(report, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            _print_impact(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
