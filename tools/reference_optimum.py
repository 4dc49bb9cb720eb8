"""The true best shape and alpha at a target CL, found on the noiseless plant (the online optimiser's limit).

    python tools/reference_optimum.py --CLt 0.65 [--CLt 0.5 ...] [--preset paper] [--z-max 10] [--json]

Two optimisers (SLSQP with the TE limit as exact linear constraints, and CMA-ES) search the optimiser's
shape space (5 Chebyshev inputs, paper eq. 2) with alpha trimmed to CL = CLt; prints CD_jig, CD_opt,
the drag reduction, alpha, z and how closely the two optimisers agree.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processes.windtunnel.optimum import reference  # noqa: E402
from processes.windtunnel.plant import DEFAULT_PRESET, PRESETS, Plant, TrimError  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--CLt", type=float, action="append", help="target lift coefficient (repeatable)")
    ap.add_argument("--preset", choices=list(PRESETS), default=DEFAULT_PRESET)
    ap.add_argument("--z-max", type=float, default=10.0, help="TE limit |z_i| in mm")
    ap.add_argument("--V", type=float, default=15.0, help="airspeed, m/s")
    ap.add_argument("--json", action="store_true", help="one JSON object")
    args = ap.parse_args(argv)
    if not args.z_max > 0:
        ap.error(f"--z-max {args.z_max} must be > 0 mm")
    plant = Plant(preset=args.preset)
    out = []
    for CLt in args.CLt or [0.35, 0.50, 0.65, 0.80]:
        try:
            r = reference(plant, CLt, args.z_max, V=args.V)
        except TrimError as exc:
            print(f"error: CLt {CLt}: {exc}", file=sys.stderr)
            return 2
        out.append(r)
        if not args.json:
            print(f"CLt {CLt:.3f}: CD_jig {r['CD_jig']:.5f}  CD_opt {r['CD_opt']:.5f}  "
                  f"reduction {r['reduction_pct']:.2f} %  alpha {r['alpha']:.2f} deg  "
                  f"(optimisers agree to {r['agreement_pct']:.4f} %)\n  z = {r['z']} mm", flush=True)
    if args.json:
        print(json.dumps({"preset": args.preset, "z_max": args.z_max, "V": args.V, "optima": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
