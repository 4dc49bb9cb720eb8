#!/usr/bin/env python3
"""Compare a run of the simulated rig with the plant's truth, then write its report again.

    python tools/compare_truth.py RUN_DIR [--hosts hosts.yaml]
    python tools/compare_truth.py --latest          # the newest directory under runs/

The experiment never sees the simulation's truth; this tool, run after it, does. From the hosts file
of the run (the windtunnel's plant parameters and the turntable's hidden eps_true) it writes
RUN_DIR/truth.json: eps_true; for each CLt of the run's optimisation phases, the plant's true optimum
in the optimiser's own space (processes/windtunnel/optimum.py, alpha trimmed, at the run's mean V and
rho); and the truth of the best measured sample (as the report picks it: report.best_index with the
run's final model): the plant at the true alpha psi + eps_true with its commanded shape, its CL, CD and
drag reduction against the true jig wing at the same CL. Then it re-writes the report with that section.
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
from processes.optimiser.report import best_index, final_predict, load_run, write_report  # noqa: E402
from processes.windtunnel.optimum import reference  # noqa: E402
from processes.windtunnel.plant import Plant  # noqa: E402
from processes.windtunnel.sim import WindTunnel  # noqa: E402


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


def truth(run_dir: Path, plant: Plant, eps_true: float) -> dict:
    run = load_run(run_dir)
    opt = [s for s in run.samples if s["phase"] == "optimisation"]
    V = float(np.mean([s["V"] for s in run.samples])) if run.samples else 15.0
    rho = float(np.mean([s["rho"] for s in run.samples])) if run.samples else 1.225
    z_max = run.domain.z_max
    optimum = {}
    for CLt in sorted({float(s["CLt"]) for s in opt}):
        print(f"compare_truth: the plant's optimum at CLt {CLt} ...", file=sys.stderr, flush=True)
        r = reference(plant, CLt, z_max, V=V, rho=rho)
        optimum[f"{CLt:g}"] = {"CD": r["CD_opt"], "alpha": r["alpha"], "CD_jig": r["CD_jig"], "u": r["u"],
                               "z": r["z"], "reduction_pct": r["reduction_pct"]}
    best_true = None
    if opt:
        CLt = float(opt[0]["CLt"])
        first = [s for s in opt if float(s["CLt"]) == CLt]
        best = first[best_index(first, CLt, final_predict(run))]
        a = plant.evaluate(best["psi"] + eps_true, np.array(best["z_ref"]), best["V"], best["rho"])
        jig = plant.trim(a.CL, np.zeros(len(plant.y_act)), best["V"], best["rho"])
        best_true = {"i": best["i"], "CLt": CLt, "CL": a.CL, "CD": a.CD, "alpha": best["psi"] + eps_true,
                     "CD_jig": jig.CD, "reduction_pct": 100.0 * (1.0 - a.CD / jig.CD)}
    return {"eps_true": eps_true, "V": V, "rho": rho, "optimum": optimum, "best_true": best_true}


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
        print(f"compare_truth: CLt {key}: the plant's optimum saves {o['reduction_pct']:.2f} % (CD {o['CD']:.5f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
