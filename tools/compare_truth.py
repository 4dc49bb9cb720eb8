#!/usr/bin/env python3
"""Compare a run of the simulated rig with the plant's truth, then write its report again.

    python tools/compare_truth.py RUN_DIR [--hosts hosts.yaml]
    python tools/compare_truth.py --latest          # the newest directory under runs/

The experiment never sees the simulation's truth; this tool, run after it, does. From the hosts file
of the run (the windtunnel's plant parameters and the turntable's hidden eps_true) it writes
RUN_DIR/truth.json:
- eps_true;
- for each CLt of the run's optimisation phases and of its report's Table III, the plant's true optimum
  in the optimiser's own space (processes/windtunnel/optimum.py, alpha trimmed, at the run's mean V
  and rho);
- the truth of each recommended shape (the run's answer, recommendations.jsonl): the plant at the true
  alpha the table would be set to for it (alpha − eps + eps_true) with its shape, its CL, CD and drag
  reduction against the true jig wing at the same CL, and its CD trimmed to CLt;
- the truth of the best measured sample (as the report picks it: report.best_index with the run's
  final model): the same at its true alpha psi + eps_true;
- Table III's shapes trimmed to their CLt on the plant: true CD above the optimum's, %.
Then it re-writes the report with that section. Progress on stderr; --json prints truth.json's content.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dsim.config import ConfigError, load  # noqa: E402
from processes.optimiser.report import (TABLE3_CLTS, best_index, final_method, load_run, optima,  # noqa: E402
                                        write_report)
from processes.windtunnel.liftingline import LiftingLineError  # noqa: E402
from processes.windtunnel.optimum import reference  # noqa: E402
from processes.windtunnel.plant import Plant, TrimError  # noqa: E402
from processes.windtunnel.sim import WindTunnel  # noqa: E402
from tools.predict_offline import against_truth  # noqa: E402


def sim_truth(hosts: str) -> tuple[Plant, float] | None:
    """The plant and eps_true of the hosts file's simulated windtunnel and turntable (None: a real rig)."""
    cfg = load(hosts)
    confs = {c.name: c for h in cfg.hosts.values() for c in h.processes.values()}
    if "windtunnel" not in confs or confs.get("turntable") is None or confs["turntable"].driver != "sim":
        return None
    wt = confs["windtunnel"]
    plant = Plant(WindTunnel.plant_params({**wt.cls.params, **wt.params}))
    tt = confs["turntable"]
    return plant, float({**tt.cls.params, **tt.params}["eps_true_deg"])


def _at(plant: Plant, alpha: float, z: np.ndarray, V: float, rho: float) -> dict:
    """The plant's CL, CD at (alpha, z) and its drag reduction against the true jig wing at that CL."""
    a = plant.evaluate(alpha, z, V, rho)
    jig = plant.trim(a.CL, np.zeros(len(plant.y_act)), V, rho)
    return {"CL": a.CL, "CD": a.CD, "alpha": alpha, "CD_jig": jig.CD, "reduction_pct": 100.0 * (1.0 - a.CD / jig.CD)}


def _recommended_true(run, plant: Plant, eps_true: float, V: float, rho: float) -> dict:
    """Per CLt, the truth of the run's last recommendation for it (the table set to alpha − eps)."""
    eps = run.misalignment["eps"] if run.misalignment else 0.0
    out = {}
    for r in run.recommendations:
        z = np.array(r["z"])
        try:
            t = _at(plant, r["alpha"] - eps + eps_true, z, V, rho)
            t["CD_trimmed"] = plant.trim(r["CLt"], z, V, rho, alpha0=t["alpha"]).CD
        except (TrimError, LiftingLineError, np.linalg.LinAlgError) as exc:
            print(f"compare_truth: the recommendation at CLt {r['CLt']:g}: {exc}", file=sys.stderr)
            continue
        out[f"{r['CLt']:g}"] = t
    return out


def truth(run_dir: Path, plant: Plant, eps_true: float) -> dict:
    run = load_run(run_dir)
    opt = [s for s in run.samples if s["phase"] == "optimisation"]
    V = float(np.mean([s["V"] for s in run.samples])) if run.samples else 15.0
    rho = float(np.mean([s["rho"] for s in run.samples])) if run.samples else 1.225
    z_max = run.domain.z_max
    references = {}
    for CLt in sorted({float(s["CLt"]) for s in opt} | set(TABLE3_CLTS)):
        print(f"compare_truth: the plant's optimum at CLt {CLt:g} ...", file=sys.stderr, flush=True)
        references[CLt] = reference(plant, CLt, z_max, V=V, rho=rho)
    optimum = {f"{CLt:g}": {"CD": r["CD_opt"], "alpha": r["alpha"], "CD_jig": r["CD_jig"], "u": r["u"],
                            "z": r["z"], "reduction_pct": r["reduction_pct"]}
               for CLt, r in references.items() if CLt in {float(s["CLt"]) for s in opt}}
    table3_true = {}
    method = final_method(run)  # the report's final model: its Table III and its rating of the samples
    if method is not None:
        table3 = [o | {"CD_hat": o["CD"]} for o in optima(method, run.domain, TABLE3_CLTS)]
        against_truth(table3, run.domain, plant, V, rho, references)
        table3_true = {f"{o['CLt']:g}": {"CD_error_pct": o["truth"].get("CD_error_pct")} for o in table3}
    best_true = None
    if opt:  # the first optimisation phase's best measured sample, as the report rates it
        CLt = float(opt[0]["CLt"])
        first = [s for s in opt if float(s["CLt"]) == CLt]
        best = first[best_index(first, CLt, None if method is None else method.predict)]
        best_true = {"i": best["i"], "CLt": CLt,
                     **_at(plant, best["psi"] + eps_true, np.array(best["z_ref"]), best["V"], best["rho"])}
    return {"eps_true": eps_true, "V": V, "rho": rho, "optimum": optimum, "best_true": best_true,
            "recommended_true": _recommended_true(run, plant, eps_true, V, rho), "table3_true": table3_true}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", nargs="?", help="a run directory (runs/<id>)")
    ap.add_argument("--latest", action="store_true", help="the newest run under runs/")
    ap.add_argument("--hosts", default="hosts.yaml", help="the hosts file the run was made with")
    ap.add_argument("--json", action="store_true", help="print truth.json's content")
    args = ap.parse_args(argv)
    if args.latest:
        runs = sorted(p for p in Path("runs").glob("*/run.json"))
        if not runs:
            ap.error("no run under runs/")
        run_dir = max(runs, key=lambda p: p.stat().st_mtime).parent
    elif args.run_dir:
        run_dir = Path(args.run_dir)
    else:
        ap.error("give RUN_DIR or --latest")
    try:
        sim = sim_truth(args.hosts)
        if sim is None:
            print(f"compare_truth: {args.hosts} runs no simulated windtunnel and turntable: no truth to compare")
            return 0
        plant, eps_true = sim
        t = truth(run_dir, plant, eps_true)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    (run_dir / "truth.json").write_text(json.dumps(t, indent=1) + "\n")
    summary = write_report(run_dir)
    if args.json:
        print(json.dumps(t))
    b = t["best_true"]
    print(f"compare_truth: {run_dir}: eps {summary.get('eps')} (true {eps_true})"
          + (f"; best sample: true CL {b['CL']:.4f}, true reduction {b['reduction_pct']:.2f} %" if b else ""))
    for key, o in t["optimum"].items():
        r = t["recommended_true"].get(key)
        print(f"compare_truth: CLt {key}: the plant's optimum saves {o['reduction_pct']:.2f} % (CD {o['CD']:.5f})"
              + ("" if r is None else f"; the recommended shape truly saves {r['reduction_pct']:.2f} % "
                 f"({100 * r['reduction_pct'] / o['reduction_pct']:.0f} % of it) at true CL {r['CL']:.4f}"))
    for key, r in t["table3_true"].items():
        print(f"compare_truth: Table III at CLt {key}: the predicted shape's true CD is "
              f"{r['CD_error_pct']:+.2f} % off the optimum's" if r["CD_error_pct"] is not None
              else f"compare_truth: Table III at CLt {key}: the predicted shape does not trim on the plant")
    return 0


if __name__ == "__main__":
    sys.exit(main())
