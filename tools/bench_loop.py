#!/usr/bin/env python3
"""Algorithm 1 off-line against the plant: how close the online optimisation gets, setting by setting.

    python tools/bench_loop.py [--json] [--seeds 1 2 3] [--wandering 150] [--iterations 15] [--average-s 8]
                               [--offline 0.35 0.5 0.65 0.8]

No rig and no bus: the noiseless plant (processes/windtunnel/plant.py, `physical` preset, V 15 m/s, rho
1.225) plus Gaussian scatter of the balance average stands for the measurement: by default the scatter
of an --average-s average of the rig's balance (processes/balance/noise.py: sigma_CL 0.006, sigma_CD
0.0012 at 8 s, the full protocol's; 0.004 and 0.0008 at the paper's 40 s), or --noise-cl/--noise-cd,
drawn in the balance's normal and axial axes and turned into the wind's by alpha as the rig's reduction
turns its forces (--wind-axes-noise: added to CL and CD as they are). Per seed: a jig sweep of --jig points
over the domain's alpha, --wandering pseudo-random samples (wander.py), each trained on as the trainer
does (offline.Trainer: by default the polynomial trend plus the networks on its residual, rbf.py;
--paper-model: the networks alone; --wander-alpha: the design's alpha bounds); then --iterations optimisation samples at --clt, each the search's optimum on
the newest model (search.py defaults), measured and trained on. Reported per seed: the true drag
reduction of the best measured sample (report.best_index, with the final model) and of the last one, as a share of the
plant's true optimum reduction at --clt, and the model's error at its own optimum (predicted over true
CD, negative: optimistic). "best" is rated by the final model, as the report does; "best_by_readings" by
the sample's own readings. With --offline CLT..., the final model then predicts the optimum at each
CLT as tools/predict_offline.py does (the same Trainer on the same samples in the same order: the same
model), and the true CD of each predicted shape trimmed to its CLT is compared with the plant's optimum
(`offline`: % above it, per CLT; the issue's target is 1 %). It separates the algorithm from the rig:
what it shows, the experiment cannot beat. One JSON object; progress on stderr.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from processes.balance import PROCESS as Balance  # noqa: E402
from processes.balance.frame import to_wind  # noqa: E402
from processes.balance.noise import average_std  # noqa: E402
from processes.optimiser.domain import Domain  # noqa: E402
from processes.optimiser.offline import (  # noqa: E402
    PAPER_MODEL,
    WIDTH,
    Trainer,
    physical_predict,
    predict_optima,
)
from processes.optimiser.reduction import AREA_M2  # noqa: E402
from processes.optimiser.report import best_index  # noqa: E402
from processes.optimiser.search import search  # noqa: E402
from processes.optimiser.wander import wander  # noqa: E402
from processes.windtunnel.liftingline import LiftingLineError  # noqa: E402
from processes.windtunnel.optimum import reference  # noqa: E402
from processes.windtunnel.plant import Plant, TrimError  # noqa: E402
from tools.predict_offline import against_truth  # noqa: E402

V, RHO = 15.0, 1.225


def say(msg: str) -> None:
    print(f"[bench_loop] {msg}", file=sys.stderr, flush=True)


class Rig:
    """The plant as the experiment sees it: (alpha, u) -> noisy [CL, CD]; the truth is kept aside.

    noise (sigma_CL, sigma_CD) is the scatter of the balance's normal and axial channels (over q∞S); with
    balance_axes it is drawn in the balance's axes and turned into the wind's by alpha, as the reduction
    does the forces (processes/balance/frame.py), so that away from alpha 0 the lift channel's larger
    scatter leaks into CD; else it is added to CL and CD as it is."""

    def __init__(self, plant: Plant, domain: Domain, noise: tuple[float, float], seed: int,
                 balance_axes: bool = True) -> None:
        self.plant, self.domain, self.noise, self.balance_axes = plant, domain, np.array(noise), balance_axes
        self.rng = np.random.default_rng(seed)

    def truth(self, x: np.ndarray) -> np.ndarray | None:
        try:
            r = self.plant.evaluate(float(x[0]), self.domain.z(x), V, RHO)
        except (LiftingLineError, np.linalg.LinAlgError):
            return None  # past stall: the lifting line has no solution
        return np.array([r.CL, r.CD])

    def measure(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        y = self.truth(x)
        if y is None:
            return None
        n_cl, n_cd = self.rng.normal(0.0, self.noise)
        if self.balance_axes:  # (n_cd, n_cl) are the axial and normal channels': into the wind's axes
            n_cl, n_cd = to_wind(n_cd, n_cl, float(x[0]))
        return y + np.array([n_cl, n_cd]), y


def average_scatter(T: float) -> tuple[float, float]:
    """(sigma_CD, sigma_CL) of a T-second average of the rig's default balance at V, RHO: the std of the Fx
    and Fy means over q∞S (at the optimum's few degrees of alpha the balance axes are nearly the wind's)."""
    Fx, Fy, _ = Balance.channels(Balance.params)
    qS = 0.5 * RHO * V**2 * AREA_M2
    return average_std(Fx, T) / qS, average_std(Fy, T) / qS


def jig_reduction(plant: Plant, CL: float, CD: float) -> float:
    """The drag reduction (%) of a true (CL, CD) against the true jig wing at the same CL."""
    return 100.0 * (1.0 - CD / plant.trim(CL, np.zeros(len(plant.y_act)), V, RHO).CD)


def run_seed(seed: int, a: argparse.Namespace, plant: Plant, domain: Domain, optimum: dict,
             references: dict[float, dict]) -> dict:
    rig = Rig(plant, domain, (a.noise_cl, a.noise_cd), seed, balance_axes=not a.wind_axes_noise)
    trainer = Trainer(domain, seed=seed, **(PAPER_MODEL if a.paper_model else {"width": a.width}))
    jig = np.column_stack([np.linspace(*domain.alpha, a.jig), np.zeros((a.jig, domain.q))])
    bounds = None if a.wander_alpha is None else (np.r_[a.wander_alpha[0], domain.lo[1:]],
                                                  np.r_[a.wander_alpha[1], domain.hi[1:]])
    for x in np.vstack([jig, wander(domain, a.wandering, seed, bounds=bounds)]):
        m = rig.measure(x)
        if m is not None:
            trainer.add(x, m[0])
    say(f"seed {seed}: {len(trainer.buffer)} samples before the optimisation")
    samples, errors = [], []
    for k in range(a.iterations):
        r = search(physical_predict(trainer.model, domain), a.clt, domain, seed=seed * 1000 + k)
        m = rig.measure(r.x)
        if m is None:
            continue
        (CL, CD), (CL_true, CD_true) = m
        samples.append({"CL": float(CL), "CD": float(CD), "CL_true": float(CL_true), "CD_true": float(CD_true),
                        "alpha": float(r.x[0]), "u_cmd": r.x[1:].tolist()})
        errors.append(100.0 * (r.CD / CD_true - 1.0))
        trainer.add(r.x, m[0])
    out = {"model_CD_error_pct_median": round(float(np.median(errors)), 2),
           "model_CD_error_pct_last": round(errors[-1], 2)}
    final = physical_predict(trainer.model, domain)
    for label, s in (("best", samples[best_index(samples, a.clt, final)]),
                     ("best_by_readings", samples[best_index(samples, a.clt)]), ("last", samples[-1])):
        try:
            red = jig_reduction(plant, s["CL_true"], s["CD_true"])
        except TrimError:
            red = float("nan")
        out[label] = {"reduction_pct": round(red, 3), "CL_error": round(abs(s["CL_true"] - a.clt), 4),
                      "of_optimum_pct": round(100 * red / optimum["reduction_pct"], 1)}
    say(f"seed {seed}: best measured {out['best']['of_optimum_pct']}% of the optimum's reduction, "
        f"last {out['last']['of_optimum_pct']}%, model CD error at its optimum {out['model_CD_error_pct_median']}%")
    if a.offline:
        optima = predict_optima(trainer.model, domain, a.offline, seed)
        against_truth(optima, domain, plant.p.preset, V, RHO, references)
        out["offline"] = {f"{o['CLt']:.2f}": round(o["truth"].get("CD_error_pct", float("nan")), 2) for o in optima}
        say(f"seed {seed}: offline, % above the true optimum's CD: {out['offline']}")
    return out


def offline_summary(per_seed: list[dict]) -> dict:
    """Per CLt over the seeds: the median, min and max % above the true optimum's CD, and how many are within 1 %."""
    rows = {clt: np.array([s["offline"][clt] for s in per_seed]) for clt in per_seed[0]["offline"]}
    return {clt: {"median": round(float(np.median(v)), 2), "min": float(v.min()), "max": float(v.max()),
                  "within_1pct": int(np.sum(v <= 1.0)), "seeds": len(v)} for clt, v in rows.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one line of JSON (default: indented)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--jig", type=int, default=18)
    ap.add_argument("--wandering", type=int, default=150)
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--clt", type=float, default=0.65)
    ap.add_argument("--average-s", type=float, default=8.0,
                    help="the balance average whose scatter the samples get (the rig's default balance noise)")
    ap.add_argument("--noise-cl", type=float, help="sigma_CL instead of --average-s's")
    ap.add_argument("--noise-cd", type=float, help="sigma_CD instead of --average-s's")
    ap.add_argument("--wind-axes-noise", action="store_true",
                    help="add the scatter to CL and CD as it is, not in the balance's axes turned by alpha")
    ap.add_argument("--paper-model", action="store_true",
                    help="the paper's networks alone (no trend, radii one neuron spacing), as the rig had before")
    ap.add_argument("--width", type=float, default=WIDTH,
                    help=f"the networks' initial radii in neuron spacings (default {WIDTH}; rbf.py)")
    ap.add_argument("--wander-alpha", type=float, nargs=2, metavar=("LO", "HI"),
                    help="the wandering design's alpha bounds (deg; a matrix's wandering bounds, u's as the domain's)")
    ap.add_argument("--offline", type=float, nargs="+", metavar="CLT",
                    help="then predict the optimum at each CLT off-line and compare it with the plant's")
    a = ap.parse_args(argv)
    if not a.average_s > 0:
        ap.error("--average-s must be > 0")
    sigma_cd, sigma_cl = average_scatter(a.average_s)
    a.noise_cl = sigma_cl if a.noise_cl is None else a.noise_cl
    a.noise_cd = sigma_cd if a.noise_cd is None else a.noise_cd
    if a.iterations < 1 or a.wandering < 1 or a.jig < 2 or min(a.noise_cl, a.noise_cd) < 0:
        ap.error("need iterations >= 1, wandering >= 1, jig >= 2 and noise >= 0")
    t0, plant, domain = time.monotonic(), Plant(preset="physical"), Domain()
    say(f"the plant's optimum at CLt {a.clt}")
    ref = reference(plant, a.clt, domain.z_max, V, RHO)
    optimum = {"reduction_pct": ref["reduction_pct"], "CD": ref["CD_opt"], "CD_jig": ref["CD_jig"]}
    references = {a.clt: ref}
    per_seed = {str(s): run_seed(s, a, plant, domain, optimum, references) for s in a.seeds}
    shares = [per_seed[str(s)]["best"]["of_optimum_pct"] for s in a.seeds]
    summary = {"best_of_optimum_pct_median": float(np.median(shares)), "min": min(shares), "max": max(shares),
               "target_pct": 85.0}
    if a.offline:
        summary["offline_CD_above_optimum_pct"] = offline_summary(list(per_seed.values()))
    result = {"config": {k: v for k, v in vars(a).items() if k != "json"}, "optimum": optimum,
              "summary": summary, "per_seed": per_seed, "wall_s": round(time.monotonic() - t0, 1)}
    print(json.dumps(result) if a.json else json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
