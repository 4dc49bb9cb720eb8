#!/usr/bin/env python3
"""A test matrix's protocol off-line against the plant: how close each optimisation method gets.

    python tools/bench_loop.py [--json | --markdown] [--matrix matrices/quick.yaml] [--methods gp rbf paper gpbo]
                               [--seeds 1 2 3] [--preset physical] [--CLt 0.5] [--offline 0.35 0.5 0.65 0.8]

No rig and no bus. The plant (processes/windtunnel/plant.py, V 15 m/s, rho 1.225) is measured through
the matrix's protocol (its baseline sweep, wandering and optimisation phases, their settle and average
times, its wind-off zeros) in time, sample after sample: the balance's noise (processes/balance/noise.py
with the rig's default balance: white, vibration, the slow wander with tau 8 s, the zero's drift) runs
at 1 kHz through the whole run, each sample is the mean of its averaging window (after --move-s for the
table and the shape, and the phase's settle_s), and the zeros are subtracted as the optimiser does
(reduction.ZeroDrift). --noise-cl/--noise-cd draw independent Gaussian scatter per sample instead.

Every method (processes/optimiser/methods.py, and "gpbo": a plain GP Bayesian optimisation on
scikit-learn, the peer) runs on the same seeds with the same noise: one seed, one noise record in
time, one wandering design. Reported per method and seed: the true drag reduction of the recommended
shape (the method's `recommend` on its final model), of the measured optimisation sample the method's
final model rates best, and of the last, each as a share of the plant's true optimum reduction at the
CLt, with the true |CL − CLt|; with --offline, the recommended shape at each CLT trimmed to it, % above
the plant's optimum CD (Table III). One JSON object (--markdown: its summary as the table of
docs/results.md); progress on stderr.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from processes.balance import PROCESS as Balance  # noqa: E402
from processes.balance.frame import to_wind  # noqa: E402
from processes.balance.noise import BalanceNoise  # noqa: E402
from processes.optimiser.domain import Domain  # noqa: E402
from processes.optimiser.matrix import Matrix, load_matrix  # noqa: E402
from processes.optimiser.methods import METHODS, make  # noqa: E402
from processes.optimiser.reduction import AREA_M2, ZeroDrift  # noqa: E402
from processes.optimiser.report import best_index  # noqa: E402
from processes.optimiser.wander import wander  # noqa: E402
from processes.windtunnel.liftingline import LiftingLineError  # noqa: E402
from processes.windtunnel.optimum import reference  # noqa: E402
from processes.windtunnel.plant import Plant, TrimError  # noqa: E402
from tools.predict_offline import against_truth  # noqa: E402

V, RHO = 15.0, 1.225
QS = 0.5 * RHO * V**2 * AREA_M2
MOVE_S = 1.3  # s a sample spends moving the table and the shape before its settle_s (./run main: ~3.1 s a sample)
ZERO_RAMP_S = 4.0  # s the wind takes to stop, and again to come back, around a wind-off zero
PEER = "gpbo"


def say(msg: str) -> None:
    print(f"[bench_loop] {msg}", file=sys.stderr, flush=True)


class Balance1kHz:
    """The rig's balance noise in time: `wait(s)` lets s seconds pass, `window(gap_s, T)` waits gap_s, then
    returns the mean force noise [Fx, Fy] (N) of a T-second window and its middle time (wind=False: off)."""

    def __init__(self, seed: int) -> None:
        p = Balance.params
        self.fs, self.q_ref = float(p["fs_hz"]), float(p["q_ref_pa"])
        self.noise = BalanceNoise(Balance.channels(p), self.fs, seed)
        self.t = 0.0

    def _mean(self, seconds: float, wind: bool) -> np.ndarray:
        n = max(1, round(seconds * self.fs))
        electrical, flow = self.noise.parts(n)
        self.t += n / self.fs
        scale = 0.5 * RHO * V**2 / self.q_ref if wind else 0.0
        return (electrical + scale * flow).mean(axis=0)[:2]

    def wait(self, seconds: float, wind: bool = True) -> None:
        if seconds > 0:
            self._mean(seconds, wind)

    def window(self, gap_s: float, T: float, wind: bool = True) -> tuple[np.ndarray, float]:
        self.wait(gap_s, wind)
        t0 = self.t
        return self._mean(T, wind), 0.5 * (t0 + self.t)


class Rig:
    """The plant measured through the matrix's protocol: (alpha, u) -> noisy [CL, CD] and the time of the
    average; the truth is kept aside."""

    def __init__(self, plant: Plant, domain: Domain, matrix: Matrix, seed: int,
                 white: tuple[float, float] | None = None, move_s: float = MOVE_S) -> None:
        self.plant, self.domain, self.matrix, self.move_s = plant, domain, matrix, move_s
        self.balance, self.white = Balance1kHz(seed), white
        self.rng = np.random.default_rng(seed)
        self.drift = ZeroDrift(2)
        self.since_zero = None if matrix.zero is None else matrix.zero.every

    def truth(self, x: np.ndarray) -> np.ndarray | None:
        try:
            r = self.plant.evaluate(float(x[0]), self.domain.z(x), V, RHO)
        except (LiftingLineError, np.linalg.LinAlgError):
            return None  # past stall: the lifting line has no solution
        return np.array([r.CL, r.CD])

    def _zero(self) -> None:
        z = self.matrix.zero
        F, t = self.balance.window(ZERO_RAMP_S + z.settle_s, z.average_s, wind=False)
        self.balance.wait(ZERO_RAMP_S + z.settle_s, wind=False)
        self.drift.add(t, F)
        self.since_zero = 0

    def measure(self, x: np.ndarray, settle_s: float, average_s: float
                ) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(measured [CL, CD], true [CL, CD], t) of a sample at x, None past stall (its time passes all the same)."""
        if self.since_zero is not None and self.since_zero >= self.matrix.zero.every:
            self._zero()
        F, t = self.balance.window(self.move_s + settle_s, average_s)
        if self.since_zero is not None:
            self.since_zero += 1
        y = self.truth(x)
        if y is None:
            return None
        if self.white is not None:
            return y + self.rng.normal(0.0, self.white), y, t
        F = F - self.drift.offset(t)
        lift, drag = to_wind(F[0], F[1], float(x[0]))
        return y + np.array([lift, drag]) / QS, y, t


class GPBO:
    """The peer: a plain GP Bayesian optimisation on scikit-learn, untuned.

    A GaussianProcessRegressor for CL and one for CD (ARD Matérn-5/2 plus white noise, targets
    normalised); each next sample the feasible random candidate of lowest CD mean − kappa·std +
    PENALTY·(CL mean − CLt)²; the recommendation the optimisation sample its final model rates best.
    `predict` is its final models' means (fitted at each call: the bench asks once)."""

    name = PEER
    uses_trainer = False
    CANDIDATES = 4000
    PENALTY = 30.0

    def __init__(self, domain: Domain, seed: int = 0, kappa: float = 1.0) -> None:
        self.domain, self.kappa, self.rng = domain, kappa, np.random.default_rng(seed)
        self.x: list[np.ndarray] = []
        self.y: list[np.ndarray] = []
        self.proposed: list[np.ndarray] = []

    def add(self, x: np.ndarray, y: np.ndarray, t: float) -> None:
        self.x.append(np.asarray(x, float))
        self.y.append(np.asarray(y, float))

    def _models(self):
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

        X, Y = self.domain.normalise(np.array(self.x)), np.array(self.y)
        out = []
        for m in range(2):
            kernel = ConstantKernel() * Matern(length_scale=np.ones(self.domain.dim), nu=2.5) + WhiteKernel(1e-2)
            out.append(GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=1,
                                                random_state=int(self.rng.integers(2**31))).fit(X, Y[:, m]))
        return out

    def _cost(self, models, xn: np.ndarray, CLt: float, kappa: float) -> np.ndarray:
        CL = models[0].predict(xn)
        CD, s = models[1].predict(xn, return_std=True)
        return CD - kappa * s + self.PENALTY * (CL - CLt) ** 2

    def propose(self, CLt: float, k: int) -> np.ndarray:
        models = self._models()
        lo, hi = self.domain.lo, self.domain.hi
        X = lo + (hi - lo) * self.rng.random((self.CANDIDATES, self.domain.dim))
        X = X[self.domain.feasible(X)]
        x = X[int(np.argmin(self._cost(models, self.domain.normalise(X), CLt, self.kappa)))]
        self.proposed.append(x)
        return x

    def recommend(self, CLt: float) -> np.ndarray:
        P = np.array(self.proposed)
        return P[int(np.argmin(self._cost(self._models(), self.domain.normalise(P), CLt, 0.0)))]

    def predict(self, X: np.ndarray) -> np.ndarray:
        xn = self.domain.normalise(X)
        return np.column_stack([m.predict(xn) for m in self._models()])


def make_method(name: str, domain: Domain, seed: int):
    return GPBO(domain, seed) if name == PEER else make(name, domain, seed)


def jig_reduction(plant: Plant, CL: float, CD: float) -> float:
    """The drag reduction (%) of a true (CL, CD) against the true jig wing at the same CL."""
    return 100.0 * (1.0 - CD / plant.trim(CL, np.zeros(len(plant.y_act)), V, RHO).CD)


def _score(plant: Plant, y_true: np.ndarray | None, CLt: float, optimum: dict) -> dict:
    if y_true is None:
        return {"reduction_pct": float("nan"), "CL_error": float("nan"), "of_optimum_pct": float("nan")}
    try:
        red = jig_reduction(plant, float(y_true[0]), float(y_true[1]))
    except TrimError:
        red = float("nan")
    return {"reduction_pct": round(red, 3), "CL_error": round(abs(float(y_true[0]) - CLt), 4),
            "of_optimum_pct": round(100 * red / optimum["reduction_pct"], 1)}


def run_method(name: str, seed: int, a: argparse.Namespace, matrix: Matrix, optimum: dict,
               references: dict[float, dict]) -> dict:
    """One method through the matrix's protocol on one seed's noise."""
    plant, domain = Plant(preset=a.preset), Domain()
    rig = Rig(plant, domain, matrix, seed, None if a.noise_cl is None else (a.noise_cl, a.noise_cd), a.move_s)
    method = make_method(name, domain, seed)
    t_search, samples, CLt = [], [], None
    for phase in matrix.phases:
        if phase.kind == "baseline":  # no misalignment off-line: alpha = psi; the sweep inside the domain teaches
            for psi in phase.psi:
                x = np.r_[psi, np.zeros(domain.q)]
                m = rig.measure(x, phase.settle_s, phase.average_s)
                if m is not None and domain.alpha[0] <= psi <= domain.alpha[1]:
                    method.add(x, m[0], m[2])
        elif phase.kind == "wandering":
            bounds = None if phase.bounds is None else (np.array([b[0] for b in phase.bounds]),
                                                         np.array([b[1] for b in phase.bounds]))
            for x in wander(domain, phase.samples, phase.seed, bounds=bounds, fraction=phase.fraction):
                m = rig.measure(x, phase.settle_s, phase.average_s)
                if m is not None:
                    method.add(x, m[0], m[2])
        elif phase.kind == "optimisation":
            CLt = phase.CLt
            for k in range(phase.samples):
                t0 = time.perf_counter()
                x = method.propose(CLt, k)
                t_search.append(time.perf_counter() - t0)
                m = rig.measure(x, phase.settle_s, phase.average_s)
                if m is None:
                    continue
                samples.append({"alpha": float(x[0]), "u_cmd": x[1:].tolist(), "true": m[1]})
                method.add(x, m[0], m[2])
    out: dict = {"search_s_median": round(float(np.median(t_search)), 3), "tunnel_s": round(rig.balance.t, 1)}
    x_rec = method.recommend(CLt)
    out["recommended"] = _score(plant, rig.truth(x_rec), CLt, optimum)
    out["recommended"]["alpha"] = round(float(x_rec[0]), 3)
    # the optimisation sample the final model rates best, as the report rates them (none: every one stalled)
    out["best"] = _score(plant, samples[best_index(samples, CLt, method.predict)]["true"] if samples else None,
                         CLt, optimum)
    out["last"] = _score(plant, samples[-1]["true"] if samples else None, CLt, optimum)
    if a.offline:
        optima = []
        for c in a.offline:
            x = x_rec if c == CLt else method.recommend(c)
            optima.append({"CLt": c, "alpha": float(x[0]), "z": domain.z(x).tolist(), "CD_hat": float("nan")})
        against_truth(optima, domain, plant, V, RHO, references)
        out["offline"] = {f"{o['CLt']:.2f}": round(o["truth"].get("CD_error_pct", float("nan")), 2) for o in optima}
    say(f"seed {seed} {name}: recommended {out['recommended']['of_optimum_pct']} % of the optimum "
        f"(|CL - CLt| {out['recommended']['CL_error']}), last {out['last']['of_optimum_pct']} %"
        + (f", offline {out['offline']}" if a.offline else ""))
    return out


def _task(args):
    name, seed, a, matrix, optimum, references = args
    return name, seed, run_method(name, seed, a, matrix, optimum, references)


def summarise(per: dict[str, dict[str, dict]], offline: bool) -> dict:
    """Per method over the seeds: median, min, max of the recommended share of the optimum and its CL error."""
    out = {}
    for name, seeds in per.items():
        rec = np.array([s["recommended"]["of_optimum_pct"] for s in seeds.values()])
        cl = np.array([s["recommended"]["CL_error"] for s in seeds.values()])
        row = {"median": float(np.nanmedian(rec)), "min": float(np.nanmin(rec)), "max": float(np.nanmax(rec)),
               "q25": float(np.nanpercentile(rec, 25)), "q75": float(np.nanpercentile(rec, 75)),
               "CL_error_max": float(np.nanmax(cl)),
               "best_median": float(np.nanmedian([s["best"]["of_optimum_pct"] for s in seeds.values()])),
               "search_s_median": float(np.median([s["search_s_median"] for s in seeds.values()])),
               "tunnel_s": float(np.median([s["tunnel_s"] for s in seeds.values()]))}
        if offline:
            clts = next(iter(seeds.values()))["offline"]
            row["offline_CD_above_optimum_pct"] = {
                c: {"median": float(np.nanmedian(v := np.array([s["offline"][c] for s in seeds.values()]))),
                    "max": float(np.nanmax(v)), "within_1pct": int(np.sum(v <= 1.0)), "seeds": len(v)}
                for c in clts}
        out[name] = row
    return out


def markdown(result: dict) -> str:
    """The summary as a Markdown table, a row per method, under the command that made it."""
    c = result["config"]
    seeds = c["seeds"]
    noise = ("the balance's noise in time" if c["noise_cl"] is None
             else f"white scatter σ_CL {c['noise_cl']}, σ_CD {c['noise_cd']}")
    listed, command = " ".join(map(str, seeds)), result["command"]
    if seeds == list(range(seeds[0], seeds[-1] + 1)):  # a range: as the shell would write it
        command = command.replace(listed, f"$(seq {seeds[0]} {seeds[-1]})")
        listed = f"{seeds[0]}–{seeds[-1]}"
    out = [f"`{command} --markdown`", "",
           f"Matrix {result['matrix']}, preset {c['preset']}, seeds {listed}, {noise}; the plant's optimum at "
           f"CLt {result['CLt']:g} saves {result['optimum']['reduction_pct']:.2f} % of the jig's drag; "
           f"{next(iter(result['summary'].values()))['tunnel_s']:.0f} s of tunnel time a run (moves, settling, "
           "averages, zeros). The recommended shape's true saving as a share of it:", "",
           "| method | median [%] | quartiles [%] | worst [%] | best [%] | max abs(CL − CLt) | proposal [s] |",
           "|---|---|---|---|---|---|---|"]
    for name, r in result["summary"].items():
        out.append(f"| {name} | {r['median']:.1f} | {r['q25']:.1f} – {r['q75']:.1f} | {r['min']:.1f} | "
                   f"{r['max']:.1f} | {r['CL_error_max']:.4f} | {r['search_s_median']:.2f} |")
    for name, r in result["summary"].items():
        for CLt, o in r.get("offline_CD_above_optimum_pct", {}).items():
            out.append(f"\n{name}, Table III at CLt {CLt}: true CD above the optimum's, median {o['median']:.2f} %, "
                       f"worst {o['max']:.2f} %, within 1 % on {o['within_1pct']} of {o['seeds']} seeds")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one line of JSON (default: indented)")
    ap.add_argument("--markdown", action="store_true", help="the summary as a Markdown table (docs/results.md)")
    ap.add_argument("--matrix", default=str(ROOT / "matrices" / "quick.yaml"), help="the protocol (a test matrix)")
    ap.add_argument("--methods", nargs="+", default=[*METHODS, PEER], choices=[*METHODS, PEER])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--preset", default="physical", help="the plant's preset (physical, paper)")
    ap.add_argument("--CLt", type=float, help="the optimisation phase's target instead of the matrix's")
    ap.add_argument("--move-s", type=float, default=MOVE_S, help="s a sample takes to move, before its settle_s")
    ap.add_argument("--noise-cl", type=float, help="independent Gaussian scatter per sample instead of the balance")
    ap.add_argument("--noise-cd", type=float, help="(with --noise-cl)")
    ap.add_argument("--offline", type=float, nargs="+", metavar="CLT",
                    help="then predict the optimum at each CLT off-line and compare it with the plant's")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    a = ap.parse_args(argv)
    if (a.noise_cl is None) != (a.noise_cd is None) or min(a.noise_cl or 0, a.noise_cd or 0) < 0:
        ap.error("--noise-cl and --noise-cd go together, each >= 0")
    if a.move_s < 0 or a.workers < 1:
        ap.error("--move-s must be >= 0 and --workers >= 1")
    try:
        matrix = load_matrix(a.matrix)
    except (OSError, ValueError) as exc:  # MatrixError is a ValueError
        ap.error(str(exc))
    opt = [p for p in matrix.phases if p.kind == "optimisation"]
    if len(opt) != 1:
        ap.error(f"{a.matrix}: the bench runs matrices with one optimisation phase (this one has {len(opt)})")
    if a.CLt is not None:
        opt = [dataclasses.replace(opt[0], CLt=a.CLt)]
        matrix = dataclasses.replace(matrix, phases=tuple(opt[0] if p.kind == "optimisation" else p
                                                          for p in matrix.phases))
    t0, plant, domain, CLt = time.monotonic(), Plant(preset=a.preset), Domain(), opt[0].CLt
    say(f"the plant's optimum at CLt {CLt}")
    ref = reference(plant, CLt, domain.z_max, V, RHO)
    optimum = {"reduction_pct": ref["reduction_pct"], "CD": ref["CD_opt"], "CD_jig": ref["CD_jig"],
               "alpha": ref["alpha"]}
    references = {CLt: ref}
    for c in a.offline or ():
        if c not in references:
            say(f"the plant's optimum at CLt {c}")
            references[c] = reference(plant, c, domain.z_max, V, RHO)
    tasks = [(name, s, a, matrix, optimum, references) for s in a.seeds for name in a.methods]
    per: dict[str, dict[str, dict]] = {name: {} for name in a.methods}
    with ProcessPoolExecutor(a.workers) as pool:
        for name, seed, out in pool.map(_task, tasks):
            per[name][str(seed)] = out
    args = [v for v in (sys.argv[1:] if argv is None else argv) if v not in ("--json", "--markdown")]
    result = {"command": " ".join(["python tools/bench_loop.py", *args]),  # without the output's flag
              "config": {k: v for k, v in vars(a).items() if k not in ("json", "markdown")}, "matrix": matrix.name,
              "CLt": CLt, "optimum": optimum, "summary": summarise(per, bool(a.offline)), "per_seed": per,
              "wall_s": round(time.monotonic() - t0, 1)}
    print(markdown(result) if a.markdown else json.dumps(result) if a.json else json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
