"""Validate the aerodynamic plant and print one JSON report (issue 3's numbers).

    python tools/validate_plant.py --json [--quick]

- lifting line vs the analytic elliptic wing (2π section, 40 stations) and vs the Glauert series for
  a rectangular wing of the same aspect ratio;
- jig polar of each preset vs the paper-derived points, and the zero-lift alpha;
- the reference optimum (SLSQP and CMA-ES) at CLt 0.35 / 0.50 / 0.65 / 0.80 for each preset;
- the scatter of CL and CD that the default balance noise leaves in 1, 5, 10 and 40 s averages;
- timings: one evaluation (warm start) and one trim, median and p99 over many calls.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processes.balance import PROCESS as Balance  # noqa: E402
from processes.balance.noise import average_std  # noqa: E402
from processes.windtunnel.liftingline import RAD, LiftingLine  # noqa: E402
from processes.windtunnel.optimum import reference  # noqa: E402
from processes.windtunnel.plant import JIG_ALPHA0_DEG, JIG_CD, JIG_CL, PRESETS, Plant  # noqa: E402

PAPER_REDUCTION_PCT = {0.35: 19.8, 0.50: 17.4, 0.65: 11.1, 0.80: 6.5}  # Table III


def linear_law(a0_per_rad: float = 2 * np.pi):
    return lambda a: (a0_per_rad * RAD * a, np.full_like(a, a0_per_rad * RAD))


def glauert_rectangular(aspect: float, alpha_deg: float, terms: int = 60) -> tuple[float, float]:
    """CL, CDi of a rectangular wing (2π sections) by Glauert's series, odd terms, collocation."""
    theta = np.arange(1, terms + 1) * np.pi / (2 * terms)
    n = 2 * np.arange(terms) + 1
    mu = 2 * np.pi / (4 * aspect)  # c a0 / (8 s) with AR = 2 s / c
    M = np.sin(np.outer(theta, n)) * (mu * n[None, :] + np.sin(theta)[:, None])
    A = np.linalg.solve(M, mu * alpha_deg * RAD * np.sin(theta))
    return float(np.pi * aspect * A[0]), float(np.pi * aspect * np.sum(n * A * A))


def lifting_line_checks(stations: int = 40, alpha: float = 5.0, span: float = 1.8) -> dict:
    out = {}
    c0 = 0.4
    ll = LiftingLine(span, lambda y: c0 * np.sqrt(1 - (y / span) ** 2), n=stations, leak=1.0)
    CL, CDi = ll.coefficients(ll.solve(np.full(stations, alpha), linear_law()))
    AR = (2 * span) ** 2 / (2 * ll.area)
    CLe = 2 * np.pi * alpha * RAD / (1 + 2 / AR)
    out["elliptic"] = {"aspect_ratio": AR, "CL": CL, "CL_exact": CLe, "CL_err_pct": 100 * (CL / CLe - 1),
                       "CDi": CDi, "CDi_exact": CLe**2 / (np.pi * AR),
                       "CDi_err_pct": 100 * (CDi / (CLe**2 / (np.pi * AR)) - 1)}
    chord = 0.3
    ll = LiftingLine(span, chord, n=stations, leak=1.0)
    CL, CDi = ll.coefficients(ll.solve(np.full(stations, alpha), linear_law()))
    AR = 2 * span / chord
    CLg, CDg = glauert_rectangular(AR, alpha)
    out["rectangular"] = {"aspect_ratio": AR, "CL": CL, "CL_glauert": CLg, "CL_err_pct": 100 * (CL / CLg - 1),
                          "CDi": CDi, "CDi_glauert": CDg, "CDi_err_pct": 100 * (CDi / CDg - 1),
                          "e_glauert": CLg**2 / (np.pi * AR * CDg)}
    return out


def balance_scatter(plant: Plant, V: float = 15.0, rho: float = 1.225) -> dict:
    """Std of CL and CD from T-second averages of the default balance noise (Fy ~ lift, Fx ~ drag)."""
    qS = 0.5 * rho * V * V * plant.ll.area
    fx, fy, _ = Balance.channels(Balance.params)
    return {f"{T:g}s": {"CL_std": average_std(fy, T) / qS, "CD_std": average_std(fx, T) / qS}
            for T in (1.0, 5.0, 10.0, 40.0)}


def timings(plant: Plant, n: int = 300) -> dict:
    rng = np.random.default_rng(1)
    z = rng.uniform(-8, 8, 12)
    plant.evaluate(2.0, z)
    ev = []
    for i in range(n):  # warm start: alpha moves a little, the shape stays (the twin's 100 Hz case)
        t = time.perf_counter()
        plant.evaluate(2.0 + 0.01 * np.sin(i), z)
        ev.append(time.perf_counter() - t)
    tr = []
    for _ in range(max(20, n // 10)):  # a new shape every time: the optimiser's case
        zz = rng.uniform(-10, 10, 12)
        t = time.perf_counter()
        plant.trim(0.5, zz)
        tr.append(time.perf_counter() - t)
    ms = lambda v, q: float(np.percentile(v, q) * 1e3)  # noqa: E731
    return {"evaluate_ms_p50": ms(ev, 50), "evaluate_ms_p99": ms(ev, 99),
            "trim_ms_p50": ms(tr, 50), "trim_ms_p99": ms(tr, 99)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print only the JSON report")
    ap.add_argument("--quick", action="store_true", help="skip the reference optima")
    ap.add_argument("--preset", action="append", choices=list(PRESETS), help="default: every preset")
    args = ap.parse_args(argv)
    say = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    report: dict = {"lifting_line": lifting_line_checks()}
    say("lifting line checks done")
    presets = {}
    for name in args.preset or list(PRESETS):
        plant = Plant(preset=name)
        zero = np.zeros(12)
        jig = [plant.trim(cl, zero) for cl in JIG_CL]
        entry = {"morph_drag_scale": PRESETS[name]["morph_drag_scale"], "dCD0": plant.dCD0, "dk": plant.dk,
                 "jig_polar": [{"CL": float(cl), "CD": r.CD, "CD_paper": float(cd), "err_pct": 100 * (r.CD / cd - 1),
                                "alpha": r.alpha} for cl, cd, r in zip(JIG_CL, JIG_CD, jig)],
                 "alpha0": plant.zero_lift_alpha()}
        entry["jig_max_err_pct"] = max(abs(j["err_pct"]) for j in entry["jig_polar"])
        if not args.quick:
            entry["optimum"] = []
            for cl in JIG_CL:
                say(f"{name}: reference optimum at CLt {cl} ...")
                r = reference(plant, float(cl))
                r["paper_reduction_pct"] = PAPER_REDUCTION_PCT[float(cl)]
                entry["optimum"].append(r)
        presets[name] = entry
    report["presets"] = presets
    report["balance_average_scatter"] = balance_scatter(Plant())
    report["timings"] = timings(Plant())
    ll = report["lifting_line"]
    report["targets"] = {
        "elliptic_within_1.5pct": max(abs(ll["elliptic"]["CL_err_pct"]), abs(ll["elliptic"]["CDi_err_pct"])) <= 1.5,
        "glauert_within_1.5pct": max(abs(ll["rectangular"]["CL_err_pct"]),
                                     abs(ll["rectangular"]["CDi_err_pct"])) <= 1.5,
        "jig_polar_within_3pct": all(p["jig_max_err_pct"] <= 3.0 for p in presets.values()),
        "alpha0_within_0.4deg": all(abs(p["alpha0"] - JIG_ALPHA0_DEG) <= 0.4 for p in presets.values()),
        "optimisers_agree_within_0.5pct": all(o["agreement_pct"] <= 0.5 for p in presets.values()
                                              for o in p.get("optimum", [])),
        "evaluate_le_1ms": report["timings"]["evaluate_ms_p50"] <= 1.0,
        "trim_le_5ms": report["timings"]["trim_ms_p50"] <= 5.0,
    }
    report["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(report, indent=None if args.json else 1, default=float))
    return 0 if all(report["targets"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
