#!/usr/bin/env python3
"""Benchmark the optimiser's computational loads (paper §VI-B) on the real 500/940 networks, in one run.

    python tools/bench_optimiser.py [--json] [--repeats 20] [--seed 0]
    python tools/bench_optimiser.py --write-run DIR   # only write the bench's plant data as a run directory

Data: the noiseless plant (processes/windtunnel/plant.py, default preset) at V 15 m/s, rho 1.225 sampled
at 15 jig points over the domain's alpha and 150 wandering points (wander.py), CL and CD with the scatter
of the rig's 40 s balance average (processes/balance/noise.py: sigma_CL 0.004, sigma_CD 0.0008); points
where the plant raises (stall) are skipped. The networks are trained on them as the experiment's trainer
does (processes/optimiser/offline.py: one iteration per sample). Measured, medians and p95 over repeats:
- CMA-ES to convergence (search.py defaults: lambda 150, the 1e-6 rule, exact TE handling + polish) for
  CLt 0.35/0.5/0.65/0.8, one run per seed: seconds, generations, evaluations, stop reasons;
- training both networks for one iteration (25 epochs, all samples), continuing from the trained state;
- both networks on 150 points;
- a proposal of the default method, gp: one sample more learnt (the GP fitted again) and its LCB searched,
  at 200 samples (the paper's protocol has 183);
- the optimum's quality against the best found on the same networks by 40 SLSQP runs from space-filling
  feasible starts (search.py's polish) and 10 CMA-ES runs with lambda 600 and a 1e-12 rule: the J and
  CD differences of the default search to that best (median, max over seeds), and of the paper's penalty
  variant (constraint="penalty") for comparison.
--write-run DIR writes the same samples as an optimiser run directory (tools/predict_offline.py reads it).
Prints one JSON object (indented without --json): figures, targets, pass flags, wall time, and which exp the
networks ran (`exp`: processes/trainer/kernels.py's SIMD) in how many threads (`threads`: its THREADS,
DSIM_KERNEL_THREADS=1 for one); progress on stderr.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # two BLAS threads give 6–24 ms p95 spikes here

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from processes.optimiser.domain import Domain  # noqa: E402
from processes.optimiser.methods import make  # noqa: E402
from processes.optimiser.offline import physical_predict, replay_training  # noqa: E402
from processes.optimiser.search import Predict, SearchResult, _polish, _Scorer, search  # noqa: E402
from processes.optimiser.wander import wander  # noqa: E402
from processes.trainer import kernels  # noqa: E402
from processes.trainer.rbf import OnboardModel  # noqa: E402
from processes.windtunnel.liftingline import LiftingLineError  # noqa: E402
from processes.windtunnel.plant import Plant  # noqa: E402
from tools.predict_offline import write_run  # noqa: E402

V, RHO = 15.0, 1.225
JIG, WANDERING = 15, 150
NOISE = (0.004, 0.0008)  # sigma of CL, CD: the rig's 40 s average (processes/balance/noise.py)
CLTS = (0.35, 0.50, 0.65, 0.80)
CLT_MAIN = 0.65  # the paper's online optimisation
SLSQP_STARTS, BIG_RUNS, BIG_POPSIZE, BIG_TOL = 40, 10, 600, 1e-12
TARGETS = {"search_median_s": 0.2, "search_p95_s": 0.5, "train_median_s": 0.15, "predict_median_ms": 0.5,
           "proposal_median_s": 1.0}
PROPOSAL_SAMPLES, SAMPLE_S = 200, 3.1  # the gp proposal's bench: samples learnt, s between their averages
PAPER = {"search_mean_s": 6.6, "search_p95_s": 9.8, "train_mean_s": 3.0, "train_p95_s": 3.2}


def say(msg: str) -> None:
    print(f"[bench_optimiser] {msg}", file=sys.stderr, flush=True)


def plant_samples(domain: Domain, seed: int, wandering: int = WANDERING) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(x (n, dim), y (n, 2), phase per sample): jig points, then wandering, measured on the plant with noise."""
    plant, rng = Plant(), np.random.default_rng(seed)
    jig = np.column_stack([np.linspace(*domain.alpha, JIG), np.zeros((JIG, domain.q))])
    X = np.vstack([jig, wander(domain, wandering, seed)])
    phases = ["baseline"] * JIG + ["wandering"] * wandering
    keep, Y = [], []
    for i, x in enumerate(X):
        try:
            r = plant.evaluate(x[0], domain.z(x), V, RHO)
        except (LiftingLineError, np.linalg.LinAlgError):
            continue  # past stall: the lifting line finds no solution
        keep.append(i)
        Y.append(np.array([r.CL, r.CD]) + rng.normal(0.0, NOISE))
    return X[keep], np.array(Y), [phases[i] for i in keep]


def stats(values: list[float] | np.ndarray, scale: float = 1.0) -> dict[str, float]:
    v = np.asarray(values, float) * scale
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max()),
            "mean": float(v.mean())}


def summary(runs: list[SearchResult]) -> dict:
    """Seconds, generations, evaluations and stop reasons of search runs."""
    return {"seconds": stats([r.seconds for r in runs]), "generations": stats([r.generations for r in runs]),
            "evaluations": stats([r.evaluations for r in runs]), "stop": dict(Counter(r.stop for r in runs)),
            "polished": sum(r.polished for r in runs), "feasible": all(r.feasible for r in runs)}


def best_found(predict: Predict, CLt: float, domain: Domain, seed: int, runs: dict[str, list[SearchResult]]
               ) -> dict:
    """The best point on the model at CLt of SLSQP multi-start, large CMA-ES runs and `runs`: x, J, CD, by whom.

    Also how many of the SLSQP and large CMA-ES runs came within 1e-6 in J of it."""
    score = _Scorer(predict, CLt, domain, penalty=False)
    found = [("slsqp", *_polish(x0, score, domain)) for x0 in wander(domain, SLSQP_STARTS, seed, order="spread")]
    big = [search(predict, CLt, domain, popsize=BIG_POPSIZE, tol=BIG_TOL, seed=10_000 + k) for k in range(BIG_RUNS)]
    found += [(name, r.x, r.J, np.array([r.CL, r.CD])) for name, rs in ({"cmaes_big": big} | runs).items()
              for r in rs]
    method, x, J, y = min(found, key=lambda f: f[2])
    close = Counter(f[0] for f in found if f[2] - J < 1e-6)
    return {"x": x.tolist(), "J": J, "CL": float(y[0]), "CD": float(y[1]), "by": method,
            "slsqp_within_1e-6": close["slsqp"], "cmaes_big_within_1e-6": close["cmaes_big"]}


def gaps(runs: list[SearchResult], best: dict) -> dict:
    """J and CD of runs against the best found (median and max over runs), and how many came within 1e-6 in J."""
    dJ = np.array([r.J - best["J"] for r in runs])
    dCD = np.array([100.0 * (r.CD / best["CD"] - 1.0) for r in runs])
    dCL = np.array([abs(r.CL - best["CL"]) for r in runs])
    return {"dJ_median": float(np.median(dJ)), "dJ_max": float(dJ.max()), "dCD_pct_median": float(np.median(dCD)),
            "dCD_pct_max": float(np.abs(dCD).max()), "dCL_max": float(dCL.max()), "within_1e-6": int(np.sum(dJ < 1e-6)),
            "runs": len(runs)}


def time_calls(fn, repeats: int) -> list[float]:
    """Seconds of each of `repeats` calls of fn() (one warm-up call first)."""
    fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def proposals(domain: Domain, seed: int, repeats: int) -> dict:
    """Seconds of `repeats` gp proposals (methods.py, the default) as on the rig: each learns one sample more
    (the GP fitted again, from its last fit) and searches its LCB, from PROPOSAL_SAMPLES samples on."""
    need = PROPOSAL_SAMPLES + repeats
    x, y, _ = plant_samples(domain, seed, need - JIG + 20)  # 20 more: some stall
    if len(x) < need:
        raise RuntimeError(f"only {len(x)} plant samples for {PROPOSAL_SAMPLES} + {repeats} proposals")
    method = make("gp", domain, seed)
    for k in range(PROPOSAL_SAMPLES):
        method.add(x[k], y[k], SAMPLE_S * k)
    method.propose(CLT_MAIN, 0)  # the fit that a run has made by then (from the default start)
    seconds = []
    for k in range(PROPOSAL_SAMPLES, PROPOSAL_SAMPLES + repeats):
        t = time.perf_counter()
        method.add(x[k], y[k], SAMPLE_S * k)
        method.propose(CLT_MAIN, k)
        seconds.append(time.perf_counter() - t)
    return stats(seconds) | {"samples": PROPOSAL_SAMPLES}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="one line of JSON")
    ap.add_argument("--repeats", type=int, default=20, help="seeds per CLt and training repeats (>= 20 for the "
                    "issue's figures); predictions: 50x as many")
    ap.add_argument("--seed", type=int, default=0, help="data (noise, wandering design) and the model")
    ap.add_argument("--write-run", type=Path, metavar="DIR", help="write the plant samples as a run directory, exit")
    args = ap.parse_args(argv)
    if args.repeats < 2:
        ap.error("--repeats must be >= 2")
    t0 = time.perf_counter()
    domain = Domain()
    say("plant samples")
    x, y, phases = plant_samples(domain, args.seed)
    if args.write_run:
        write_run(args.write_run, x, y, phases, domain, V=V, rho=RHO)
        say(f"{len(x)} samples written to {args.write_run}")
        return 0
    say(f"{len(x)} samples: replaying the online training (500/940 networks)")
    t = time.perf_counter()
    model, _, history = replay_training((x, y), domain, seed=args.seed)
    data = {"samples": len(x), "jig": phases.count("baseline"), "wandering": phases.count("wandering"),
            "noise_CL_CD": NOISE, "V": V, "rho": RHO, "iterations": len(history),
            "replay_s": round(time.perf_counter() - t, 2), "final": history[-1]}
    predict = physical_predict(model, domain)
    xn = domain.normalise(x)

    say("prediction: both networks on 150 points")
    pts = xn[:150]
    predict_ms = stats(time_calls(lambda: model.predict(pts), 50 * args.repeats), 1e3)

    say("training: one iteration on all samples")
    copy = OnboardModel.from_arrays(model.to_arrays())  # trained on: the searches below use the model
    train = stats(time_calls(lambda: copy.train(xn, y), args.repeats)) | {"samples": len(x)}

    say(f"gp proposals: a sample more, the GP fitted again and its LCB searched, at {PROPOSAL_SAMPLES} samples")
    proposal = proposals(domain, args.seed, args.repeats)

    searches, quality, pooled = {}, {}, []
    for CLt in CLTS:
        say(f"CLt {CLt}: {args.repeats} searches, exact and penalty; the best found")
        search(predict, CLt, domain, seed=args.repeats)  # warm-up, a seed apart from the timed ones
        exact = [search(predict, CLt, domain, seed=s) for s in range(args.repeats)]
        penalty = [search(predict, CLt, domain, constraint="penalty", seed=s) for s in range(args.repeats)]
        best = best_found(predict, CLt, domain, args.seed, {"exact": exact, "penalty": penalty})
        searches[str(CLt)] = summary(exact)
        pooled += exact
        quality[str(CLt)] = {"best": best, "exact": gaps(exact, best),
                             "penalty": gaps(penalty, best) | {"search": summary(penalty)}}
    searches["all"] = summary(pooled)
    main_s, all_s = searches[str(CLT_MAIN)]["seconds"], searches["all"]["seconds"]
    passed = {"search_median": main_s["median"] <= TARGETS["search_median_s"],
              "search_p95": main_s["p95"] <= TARGETS["search_p95_s"],
              "search_all_CLt_p95": all_s["p95"] <= TARGETS["search_p95_s"],
              "search_converged": searches["all"]["stop"] == {"tol": len(pooled)},
              "train_median": train["median"] <= TARGETS["train_median_s"],
              "predict_median": predict_ms["median"] <= TARGETS["predict_median_ms"],
              "proposal_median": proposal["median"] <= TARGETS["proposal_median_s"]}
    report = {"seed": args.seed, "repeats": args.repeats, "exp": kernels.SIMD, "threads": kernels.THREADS, "data": data,
              "search": searches, "train_s": train, "gp_proposal_s": proposal,
              "predict_ms": predict_ms, "quality": quality, "targets": TARGETS, "paper": PAPER,
              "pass": passed, "all_pass": all(passed.values()), "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
