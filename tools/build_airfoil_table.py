"""Build the section table of the morphing NACA 6510 with NeuralFoil (build time only).

The camber line aft of the morph start x_m is displaced smoothly, d(x) = z * ((x - x_m) / (1 - x_m))^2
(C1 at x_m, thickness kept), so that the trailing edge moves by z (positive = TE down, more camber).
For every z/c of the grid NeuralFoil evaluates cl, cd, cm over effective alpha and Reynolds number.
The plant (processes/windtunnel/aero/sections.py) only interpolates the committed table.

NeuralFoil pulls in aerosandbox and casadi (~300 MB), so it is not a project dependency:

    python3 -m venv /tmp/nf && /tmp/nf/bin/pip install 'neuralfoil>=0.3,<0.4' 'aerosandbox>=4.2,<5'
    /tmp/nf/bin/python tools/build_airfoil_table.py [--x-morph 0.65] [-o processes/windtunnel/data/...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "processes" / "windtunnel" / "data" / "naca6510_morph.npz"

ALPHA_DEG = np.arange(-20.0, 20.0 + 1e-9, 0.5)  # effective (section) angle of attack
Z_OVER_C = np.round(np.arange(-0.06, 0.06 + 1e-9, 0.005), 4)  # TE displacement / chord, ±18 mm at c = 0.3 m
# chords 0.2–0.6 m at 10–30 m/s in air (nu 1.46e-5 m²/s at 15 °C): Re 1.4e5 .. 1.2e6; a little margin
RE = np.geomspace(1.0e5, 1.6e6, 9)


def morphed_coordinates(base: np.ndarray, z_over_c: float, x_morph: float) -> np.ndarray:
    """Airfoil coordinates (x, y; y up = suction side) with the camber line displaced aft of x_morph."""
    x, y = base[:, 0], base[:, 1]
    s = np.clip((x - x_morph) / (1.0 - x_morph), 0.0, None)
    return np.column_stack([x, y - z_over_c * s**2])  # TE down = -y


def build(x_morph: float, model_size: str) -> dict[str, np.ndarray]:
    import aerosandbox as asb
    import neuralfoil as nf

    base = asb.Airfoil("naca6510").repanel(n_points_per_side=200).coordinates
    shape = (len(ALPHA_DEG), len(Z_OVER_C), len(RE))
    out = {k: np.empty(shape) for k in ("cl", "cd", "cm", "confidence")}
    a_grid, re_grid = np.meshgrid(ALPHA_DEG, RE, indexing="ij")
    for j, zc in enumerate(Z_OVER_C):
        af = asb.Airfoil(name=f"naca6510 z/c={zc}", coordinates=morphed_coordinates(base, zc, x_morph))
        r = nf.get_aero_from_airfoil(af, alpha=a_grid.ravel(), Re=re_grid.ravel(), model_size=model_size)
        for key, name in (("cl", "CL"), ("cd", "CD"), ("cm", "CM"), ("confidence", "analysis_confidence")):
            out[key][:, j, :] = np.asarray(r[name]).reshape(len(ALPHA_DEG), len(RE))
        print(f"z/c {zc:+.3f}: cl(0°, Re 3e5) = {np.interp(0, ALPHA_DEG, out['cl'][:, j, 4]):.3f}",
              file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--x-morph", type=float, default=0.65, help="morph start as a fraction of the chord")
    ap.add_argument("--model-size", default="xxlarge", help="NeuralFoil model size")
    ap.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if not 0.3 <= args.x_morph <= 0.9:
        ap.error(f"--x-morph {args.x_morph} must be in 0.3..0.9 (a fraction of the chord)")
    import neuralfoil

    t0 = time.perf_counter()
    table = build(args.x_morph, args.model_size)
    meta = {"airfoil": "NACA 6510", "x_morph": args.x_morph, "morph": "camber += z*((x-x_m)/(1-x_m))^2",
            "neuralfoil": neuralfoil.__version__, "model_size": args.model_size,
            "axes": ["alpha_deg", "z_over_c", "Re"], "built_s": round(time.perf_counter() - t0, 1)}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.output, alpha_deg=ALPHA_DEG, z_over_c=Z_OVER_C, Re=RE,
                        meta=np.array(json.dumps(meta)), **table)
    print(json.dumps({"output": str(args.output), **meta}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
