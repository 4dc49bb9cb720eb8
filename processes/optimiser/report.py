"""The run report (paper §VI): Figs. 12, 13, 14, 16, 17 and Tables II, III from a run directory `runs/<id>/`.

`load_run` reads and checks the record the optimiser process writes (run.json, samples.jsonl,
baseline.json, misalignment.json, training.jsonl, model.npz, recommendations.jsonl, and the simulated
rig's truth.json); every
file but run.json may be missing (that part of the report says "not run"), and a malformed one raises
ValueError naming the file and the problem. `write_report` writes report.md, summary.json and the PNGs.
Choices:
- The baseline is the jig polar fitted to baseline.json (the sweep reduced with the final eps, §VI-A);
  drag reductions are 1 − CD/CD_jig(CL) at the same CL (DESIGN §4) and the L/D gain at the same CL is
  CD_jig(CL)/CD − 1.
- The run's answer is the recommended shape of each optimisation phase (recommendations.jsonl: the
  run's optimisation method on its final model, methods.py).
- The final model is the run's method (run.json's `method`, "rbf" for runs from before it was kept)
  given the training stream again (`final_method`): for "rbf" and "paper" that is model.npz itself, the
  trainer's; "gp" is fitted anew to the stream and its times.
- The best measured sample of a CLt is the one of lowest eq. 3 cost J(CL, CD, CLt), the criterion the
  optimiser minimises, as the final model rates the measured points: it weighs L/D against the miss of
  the target as the paper's choice of its iteration 12 (CL 0.642 at CLt 0.65, §VI-C) does.
- Table II is the paper's offline replay (§VI-D): the training stream (the process sends each wandering
  and optimisation sample when measured, and the sweep's points inside the domain, reduced with eps,
  when the misalignment phase runs) replayed through a `Trainer` of the final model's kind (its sizes,
  with or without the trend) that holds 25 % out, and that model on the held-out fold. The online
  trainer learnt every sample, so the final model itself has no validation fold. The fold keys depend
  on the arrival order only (`replay`). Non-finite samples are left out (the buffer refuses them).
  NRMSE = RMSE / (max − min of the validation targets) (§VI-D).
- Table III is the final model's recommendation at each CLt, compared with the jig polar at CLt.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from processes.trainer.buffer import ReplayBuffer
from processes.trainer.rbf import OnboardModel
from processes.wing.geometry import N_ACTUATORS, SPAN_M, actuator_y
from processes.wing.shape import z_of_u

from .cost import J
from .domain import Domain
from .matrix import Phase, parse_matrix
from .methods import METHODS, GaussianProcess, Method, make
from .offline import HOLD_OUT, PAPER_MODEL, WIDTH, replay_training
from .reduction import JigPolar, ZeroDrift, drag_reduction

PHASES = ("baseline", "wandering", "optimisation")  # the kinds of phase that measure samples
CL_BAND = 0.015  # Fig. 13: the band about CLt drawn around the target
# Paper Table II: final validation RMSE and NRMSE (%)
PAPER_TABLE2 = {"CL": (0.0147, 2.34), "CD": (0.0026, 2.50), "L/D": (0.2818, 7.75)}
# Paper Table III: CLt -> (CD, L/D, alpha deg, CD reduction %) of the predicted optimal shapes
PAPER_TABLE3 = {0.35: (0.02762, 12.67, -2.50, 19.8), 0.50: (0.04188, 11.94, -1.05, 17.4),
                0.65: (0.06282, 10.35, 0.81, 11.1), 0.80: (0.09023, 8.87, 2.97, 6.5)}
# Paper §VI-C: the best measured sample at CLt 0.65 (iteration 12): CL, L/D, CD reduction %
PAPER_BEST = {0.65: (0.642, 10.015, 7.8)}
DPI = 110
TABLE3_CLTS = (0.35, 0.50, 0.65, 0.80)


# --- reading and checking the record

Check = tuple[str, Callable[[Any], bool]]  # (what is expected, test)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


NUM: Check = ("a number", _is_num)
INT: Check = ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool))
STR: Check = ("a string", lambda v: isinstance(v, str))
DICT: Check = ("an object", lambda v: isinstance(v, dict))


def _vec(n: int, nullable_items: bool = False) -> Check:
    item = (lambda x: x is None or _is_num(x)) if nullable_items else _is_num
    return (f"a list of {n} numbers" + (" or nulls" if nullable_items else ""),
            lambda v: isinstance(v, list) and len(v) == n and all(item(x) for x in v))


def _nullable(check: Check) -> Check:
    return (check[0] + " or null", lambda v: v is None or check[1](v))


def _check(obj: Any, schema: dict[str, Check], where: str) -> dict:
    """obj if it is an object with every key of schema as described, else ValueError naming where."""
    if not isinstance(obj, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    for key, (what, ok) in schema.items():
        if key not in obj:
            raise ValueError(f"{where}: missing key {key!r}")
        if not ok(obj[key]):
            raise ValueError(f"{where}: {key!r} must be {what}, got {obj[key]!r}")
    return obj


def _read_json(path: Path) -> Any:
    """The parsed file, or None if it does not exist."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from None


def _read_jsonl(path: Path, schema: dict[str, Check]) -> list[dict]:
    """The checked objects of a JSON-lines file, [] if it does not exist (blank lines are skipped)."""
    if not path.is_file():
        return []
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path} line {n}: not valid JSON: {exc}") from None
        rows.append(_check(obj, schema, f"{path} line {n}"))
    return rows


RUN_SCHEMA = {"id": STR, "started": STR, "matrix": DICT, "domain": DICT}
DOMAIN_SCHEMA = {"alpha": _vec(2), "u": _vec(2), "q": INT, "z_max": NUM}
BASELINE_SCHEMA = {"eps": NUM, "points": ("a list", lambda v: isinstance(v, list))}
POINT_SCHEMA = {"psi": NUM, "alpha": NUM, "CL": NUM, "CD": NUM}
MISALIGNMENT_SCHEMA = {"eps": NUM, "iterations": INT, "alpha0": NUM, "slope": NUM, "residual": NUM,
                       "alpha0_theory": NUM}
TRAINING_SCHEMA = {"version": INT, "rmse_train": _vec(2, True), "rmse_val": _vec(2, True)}
ZERO_SCHEMA = {"t": NUM, "F": _vec(3), "F_se": _vec(3), "before_sample": INT}
OPTIMUM_SCHEMA = {"CD": NUM, "alpha": NUM, "CD_jig": NUM, "reduction_pct": NUM}  # and u (q numbers)
BEST_TRUE_SCHEMA = {"CL": NUM, "CD": NUM, "reduction_pct": NUM}
RECOMMENDED_TRUE_SCHEMA = BEST_TRUE_SCHEMA | {"CD_trimmed": _nullable(NUM)}


def _recommendation_schema(q: int) -> dict[str, Check]:
    return {"method": STR, "CLt": NUM, "alpha": NUM, "u": _vec(q), "z": _vec(N_ACTUATORS), "CL_hat": NUM,
            "CD_hat": NUM}


HYPER: Check = ("an object of lift and drag log hyperparameters (numbers)",
                lambda v: isinstance(v, dict) and set(v) <= {"lift", "drag"}
                and all(isinstance(t, list) and all(_is_num(x) for x in t) for t in v.values()))


def _sample_schema(q: int) -> dict[str, Check]:
    return {"i": INT, "phase": (f"one of {', '.join(PHASES)}", lambda v: v in PHASES), "CLt": _nullable(NUM),
            "psi": NUM, "eps": NUM, "alpha": NUM, "u_cmd": _vec(q), "z_ref": _vec(N_ACTUATORS),
            "CL": NUM, "CD": NUM, "CL_se": NUM, "CD_se": NUM, "z_meas": _nullable(_vec(N_ACTUATORS)),
            "prediction": _nullable(_vec(2)), "t": NUM, "duration_s": NUM}


@dataclass(frozen=True)
class Run:
    """A run directory's record, checked; absent optional files are None (or empty lists)."""

    dir: Path
    info: dict  # run.json
    domain: Domain
    phases: tuple[Phase, ...]  # the test matrix
    samples: list[dict]  # samples.jsonl, in order
    counts: tuple[int, ...]  # samples measured per phase (0 for misalignment)
    baseline_at: int | None  # samples measured before the misalignment phase taught the sweep
    baseline: dict | None
    misalignment: dict | None
    training: list[dict]
    zeros: list[dict]  # zeros.jsonl: the balance's wind-off zeros
    model: OnboardModel | None
    truth: dict | None
    recommendations: list[dict]  # recommendations.jsonl: per optimisation phase, the shape handed over

    @property
    def method(self) -> str:
        """The run's optimisation method (methods.py)."""
        return self.info.get("method", "rbf")


def load_run(run_dir: str | Path) -> Run:
    """Read and check `runs/<id>/`: FileNotFoundError without run.json, ValueError on a malformed file."""
    d = Path(run_dir)
    info = _read_json(d / "run.json")
    if info is None:
        raise FileNotFoundError(f"{d / 'run.json'} does not exist: {d} is not a run directory")
    _check(info, RUN_SCHEMA, f"{d / 'run.json'}")
    dom = _check(info["domain"], DOMAIN_SCHEMA, f"{d / 'run.json'}: domain")
    try:
        domain = Domain(tuple(dom["alpha"]), tuple(dom["u"]), dom["q"], float(dom["z_max"]))
    except ValueError as exc:
        raise ValueError(f"{d / 'run.json'}: {exc}") from None
    phases = parse_matrix(info["matrix"], f"{d / 'run.json'}: matrix").phases  # MatrixError is a ValueError
    samples = _read_jsonl(d / "samples.jsonl", _sample_schema(domain.q))
    for k, s in enumerate(samples):
        if s["i"] != k:
            raise ValueError(f"{d / 'samples.jsonl'}: sample {k} has i = {s['i']} (expected in order from 0)")
        if s["phase"] == "optimisation" and s["CLt"] is None:
            raise ValueError(f"{d / 'samples.jsonl'}: optimisation sample {k} has no CLt")
    counts, baseline_at = _assign(phases, samples, d / "samples.jsonl")
    baseline = _read_json(d / "baseline.json")
    if baseline is not None:
        _check(baseline, BASELINE_SCHEMA, str(d / "baseline.json"))
        for k, p in enumerate(baseline["points"]):
            _check(p, POINT_SCHEMA, f"{d / 'baseline.json'}: point {k}")
    misalignment = _read_json(d / "misalignment.json")
    if misalignment is not None:
        _check(misalignment, MISALIGNMENT_SCHEMA, str(d / "misalignment.json"))
    if info.get("method", "rbf") not in METHODS:
        raise ValueError(f"{d / 'run.json'}: method {info['method']!r} is not one of {', '.join(METHODS)}")
    training = _read_jsonl(d / "training.jsonl", TRAINING_SCHEMA)
    zeros = _read_jsonl(d / "zeros.jsonl", ZERO_SCHEMA)
    recommendations = _read_jsonl(d / "recommendations.jsonl", _recommendation_schema(domain.q))
    for k, r in enumerate(recommendations):
        if "hyper" in r:
            _check(r, {"hyper": HYPER}, f"{d / 'recommendations.jsonl'} line {k + 1}")
    return Run(d, info, domain, phases, samples, counts, baseline_at, baseline, misalignment, training, zeros,
               _load_model(d / "model.npz", domain), _load_truth(d / "truth.json", domain), recommendations)


def _assign(phases: Sequence[Phase], samples: list[dict], where: Path) -> tuple[tuple[int, ...], int | None]:
    """Samples per matrix phase (phases measure in order, a stopped run ends early) and where the sweep
    entered training (the first misalignment phase; None without one)."""
    counts, k, baseline_at = [], 0, None
    for phase in phases:
        if phase.kind == "misalignment" and baseline_at is None:
            baseline_at = k
        n = 0
        while n < phase.measures and k < len(samples) and samples[k]["phase"] == phase.kind:
            n, k = n + 1, k + 1
        counts.append(n)
    if k < len(samples):
        raise ValueError(f"{where}: sample {k} ({samples[k]['phase']}) does not follow the test matrix's phases "
                         f"({', '.join(f'{p.kind} {p.measures}' for p in phases)})")
    return tuple(counts), baseline_at


def _load_model(path: Path, domain: Domain) -> OnboardModel | None:
    if not path.is_file():
        return None
    try:
        with np.load(path) as arrays:
            model = OnboardModel.from_arrays(dict(arrays))
    except (OSError, ValueError, KeyError, IndexError, TypeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a saved OnboardModel: {exc}") from None
    if model.dim != domain.dim or model.n_out != 2:
        raise ValueError(f"{path}: the model maps {model.dim} inputs to {model.n_out} outputs, "
                         f"expected {domain.dim} to 2 (CL, CD)")
    return model


def _load_truth(path: Path, domain: Domain) -> dict | None:
    truth = _read_json(path)
    if truth is None:
        return None
    _check(truth, {"eps_true": NUM, "optimum": DICT, "best_true": _nullable(DICT)}, str(path))
    for key, opt in truth["optimum"].items():
        try:
            float(key)
        except ValueError:
            raise ValueError(f"{path}: optimum key {key!r} is not a CLt") from None
        _check(opt, OPTIMUM_SCHEMA | {"u": _vec(domain.q)}, f"{path}: optimum {key}")
    if truth["best_true"] is not None:
        _check(truth["best_true"], BEST_TRUE_SCHEMA, f"{path}: best_true")
    for key, r in truth.get("recommended_true", {}).items():
        _check(r, RECOMMENDED_TRUE_SCHEMA, f"{path}: recommended_true {key}")
    for key, r in truth.get("table3_true", {}).items():
        _check(r, {"CD_error_pct": _nullable(NUM)}, f"{path}: table3_true {key}")
    return truth


# --- the training stream and its validation fold

@dataclass(frozen=True)
class Replay:
    """The samples the trainer received, in order, and the buffer's folds over them."""

    x: np.ndarray  # (n, dim) physical (alpha deg, u mm)
    y: np.ndarray  # (n, 2) measured CL, CD
    t: np.ndarray  # (n,) s: the middle of each sample's average (NaN where the record has none)
    train: np.ndarray  # indices into x, y
    val: np.ndarray


def replay(run: Run, fraction: float = HOLD_OUT, seed: int = 0) -> Replay:
    """The training stream of a run replayed into `ReplayBuffer(capacity=n, seed=seed)`, split at fraction.

    The stream is every wandering and optimisation sample in order, with the sweep's points inside the
    domain (baseline.json, reduced with eps) where the misalignment phase ran (the optimiser process's
    order); non-finite samples are left out."""
    rows, times = [], []
    sweep = [s.get("t_average", math.nan) for s in run.samples if s["phase"] == "baseline"]
    for k, s in enumerate(run.samples + [None]):  # None: the sweep may be taught after the last sample
        if k == run.baseline_at and run.baseline is not None:
            for p, t in zip(run.baseline["points"], sweep + [math.nan] * len(run.baseline["points"])):
                if run.domain.alpha[0] <= p["alpha"] <= run.domain.alpha[1]:
                    rows.append(np.r_[p["alpha"], np.zeros(run.domain.q), p["CL"], p["CD"]])
                    times.append(t)
        if s is not None and s["phase"] != "baseline":
            rows.append(np.r_[s["alpha"], s["u_cmd"], s["CL"], s["CD"]])
            times.append(s.get("t_average", math.nan))
    keep = [k for k, r in enumerate(rows) if np.all(np.isfinite(r))]
    data = np.array([rows[k] for k in keep]).reshape(-1, run.domain.dim + 2)
    # capacity >= the buffer's 10 neighbours; nothing is replaced, and the keys depend on the order only
    buffer = ReplayBuffer(max(len(data), 10), run.domain.dim, 2, seed=seed)
    for r in data:
        buffer.add(r[:-2], r[-2:])
    train, val = buffer.split(fraction)
    return Replay(data[:, :-2], data[:, -2:], np.array([times[k] for k in keep], float), train, val)


def final_method(run: Run, rep: Replay | None = None) -> Method | None:
    """The run's method (`Run.method`) on its final model: "rbf" and "paper" on model.npz (None without
    it), "gp" fitted to the training stream `rep` (default: `replay(run)`) at its times from the
    hyperparameters of the run's last recommendation, so that it is the model that recommendation was
    made on (None without samples, or where the record has no times)."""
    if run.method != "gp":
        return None if run.model is None else make(run.method, run.domain, int(run.info.get("seed", 0)),
                                                   model=lambda: run.model)
    rep = replay(run) if rep is None else rep
    if len(rep.x) == 0 or not np.all(np.isfinite(rep.t)):
        return None
    hyper = next((r["hyper"] for r in reversed(run.recommendations) if "hyper" in r), None)
    method = GaussianProcess(run.domain, int(run.info.get("seed", 0)), hyper=hyper)
    for x, y, t in zip(rep.x, rep.y, rep.t):
        method.add(x, y, float(t))
    return method


# --- the numbers

def _key(CLt: float) -> str:
    return f"{CLt:g}"


def _pct(v: float) -> float:
    return 100.0 * float(v)


def _polar(run: Run) -> JigPolar | None:
    if run.baseline is None:
        return None
    pts = run.baseline["points"]
    try:
        return JigPolar.fit([p["CL"] for p in pts], [p["CD"] for p in pts])
    except ValueError as exc:
        raise ValueError(f"{run.dir / 'baseline.json'}: {exc}") from None


def _jig(polar: JigPolar | None, CL) -> np.ndarray:
    """CD_jig at CL, NaN without a polar."""
    return np.full(np.shape(CL), np.nan) if polar is None else polar(CL)


def _optimisation(run: Run) -> dict[float, list[dict]]:
    """Optimisation samples per CLt, in order."""
    groups: dict[float, list[dict]] = {}
    for s in run.samples:
        if s["phase"] == "optimisation":
            groups.setdefault(float(s["CLt"]), []).append(s)
    return groups


def best_index(samples: Sequence[dict], CLt: float, predict: Callable[[np.ndarray], np.ndarray] | None = None) -> int:
    """Which of an optimisation phase's measured samples is its best: the lowest eq. 3 cost J(CL, CD, CLt).

    With `predict` (the final model, physical (n, dim) -> (n, 2), trained on every measurement, these
    included), J is the model's at the measured points: the fit averages the balance's scatter out, where
    one reading carries all of it, and the lowest of 15 noisy readings is as much the luckiest as the best
    (the usual recommendation of noisy black-box optimisation). Without, J of the readings themselves."""
    if predict is not None:
        CL, CD = predict(_points(samples)).T
    else:
        CL, CD = np.array([s["CL"] for s in samples]), np.array([s["CD"] for s in samples])
    return int(np.argmin(J(CL, CD, CLt)))


def _points(samples: Sequence[dict]) -> np.ndarray:
    """(n, dim) the physical points (alpha, u) the samples were taken at."""
    return np.array([[s["alpha"], *s["u_cmd"]] for s in samples], float)


def _best(groups: dict[float, list[dict]], polar: JigPolar | None,
          predict: Callable[[np.ndarray], np.ndarray] | None) -> dict[str, dict]:
    """Per CLt, the best measured sample (`best_index`), with its drag reduction at its CL."""
    out = {}
    for CLt, ss in groups.items():
        k = best_index(ss, CLt, predict)
        s = ss[k]
        CL, CD = s["CL"], s["CD"]
        rated = predict(_points([s]))[0] if predict else (math.nan, math.nan)
        out[_key(CLt)] = {"CLt": CLt, "i": s["i"], "iteration": k + 1, "iterations": len(ss), "alpha": s["alpha"],
                          "u": s["u_cmd"], "CL": CL, "CD": CD, "CL_error": abs(CL - CLt),
                          "LD": float(np.divide(CL, CD)), "CD_jig": float(_jig(polar, CL)),
                          "reduction_pct": _pct(drag_reduction(CL, CD, polar)) if polar else math.nan,
                          "in_band": abs(CL - CLt) <= CL_BAND, "rated_by": "model" if predict else "measurement",
                          "CL_model": float(rated[0]), "CD_model": float(rated[1])}
    return out


def held_out_model(final: OnboardModel, rep: Replay, domain: Domain, seed: int = 0) -> OnboardModel:
    """The offline replay of §VI-D: a model of the final one's kind trained, sample by sample, on rep's
    training fold only (the same fold: the buffer's keys depend on the arrival order only)."""
    kind = {"width": WIDTH} if final.trend is not None else PAPER_MODEL
    model, _, _ = replay_training((rep.x, rep.y), domain, final.sizes, seed, HOLD_OUT, **kind)
    return model


def _table2(final: OnboardModel, rep: Replay, domain: Domain) -> dict | None:
    """Paper Table II on the held-out fold (`held_out_model`): RMSE and NRMSE (%) of CL, CD and L/D = CL/CD."""
    if rep.val.size < 2:
        return None
    model = held_out_model(final, rep, domain)
    y = rep.y[rep.val]
    p = model.predict(domain.normalise(rep.x[rep.val]))
    pt = model.predict(domain.normalise(rep.x[rep.train])) if rep.train.size else np.full((0, 2), np.nan)
    out: dict[str, Any] = {"n_train": int(rep.train.size), "n_val": int(rep.val.size)}
    for name, yt, yp, tt, tp in (("CL", y[:, 0], p[:, 0], rep.y[rep.train, 0], pt[:, 0]),
                                 ("CD", y[:, 1], p[:, 1], rep.y[rep.train, 1], pt[:, 1]),
                                 ("L/D", y[:, 0] / y[:, 1], p[:, 0] / p[:, 1],
                                  rep.y[rep.train, 0] / rep.y[rep.train, 1], pt[:, 0] / pt[:, 1])):
        rmse = float(np.sqrt(np.mean((yp - yt) ** 2)))
        width = float(np.ptp(yt))
        out[name] = {"rmse": rmse, "nrmse_pct": 100.0 * rmse / width if width > 0 else math.nan,
                     "rmse_train": float(np.sqrt(np.mean((tp - tt) ** 2))) if tt.size else math.nan,
                     "paper_rmse": PAPER_TABLE2[name][0], "paper_nrmse_pct": PAPER_TABLE2[name][1]}
    return out


def optima(method: Method, domain: Domain, CLts: Sequence[float] = TABLE3_CLTS) -> list[dict]:
    """The method's recommendation at each CLt: its alpha, u, z, feasibility and the model's CL and CD there."""
    out = []
    for CLt in CLts:
        x = method.recommend(float(CLt))
        CL, CD = (float(v) for v in method.predict(x[None])[0])
        out.append({"CLt": float(CLt), "CL": CL, "CD": CD, "alpha": float(x[0]), "u": x[1:].tolist(),
                    "z": domain.z(x).tolist(), "feasible": bool(domain.feasible(x))})
    return out


def _table3(method: Method, domain: Domain, polar: JigPolar | None, CLts: Sequence[float]) -> dict[str, dict]:
    """Paper Table III: the final model's recommendation at each CLt (`optima`), its L/D and CD reduction at CLt."""
    out = {}
    for o in optima(method, domain, CLts):
        CLt = o["CLt"]
        paper = PAPER_TABLE3.get(round(CLt, 6))
        out[_key(CLt)] = o | {"LD": float(np.divide(o["CL"], o["CD"])), "CD_jig": float(_jig(polar, CLt)),
                              "reduction_pct": _pct(drag_reduction(CLt, o["CD"], polar)) if polar else math.nan,
                              "paper": None if paper is None else dict(zip(("CD", "LD", "alpha", "reduction_pct"),
                                                                            paper, strict=True))}
    return out


def _recommended(run: Run, polar: JigPolar | None) -> dict[str, dict]:
    """Per CLt, the run's answer (the last recommendation for it), with the model's CD reduction at CLt."""
    out = {}
    for r in run.recommendations:
        out[_key(r["CLt"])] = {**{k: r[k] for k in ("method", "CLt", "alpha", "u", "z", "CL_hat", "CD_hat")},
                               "reduction_pct": (_pct(drag_reduction(r["CLt"], r["CD_hat"], polar)) if polar
                                                 else math.nan)}
    return out


def _truth(run: Run, best: dict[str, dict], table3: dict[str, dict] | None, eps: float | None) -> dict | None:
    """The run against the simulated plant's truth: eps error, the true optimum against the recommended
    shape's and the best measured sample's true reductions, and Table III's shapes' true CD."""
    t = run.truth
    if t is None:
        return None
    rows = {}
    for key, opt in t["optimum"].items():
        k = _key(float(key))
        b, p = best.get(k), (table3 or {}).get(k)
        rec = t.get("recommended_true", {}).get(k)
        achieved = b["reduction_pct"] if b else math.nan
        recommended = rec["reduction_pct"] if rec else math.nan
        rows[k] = {"CD": opt["CD"], "alpha": opt["alpha"], "CD_jig": opt["CD_jig"],
                   "reduction_pct": opt["reduction_pct"], "u": opt["u"],
                   "recommended_pct": recommended,
                   "recommended_ratio": float(np.divide(recommended, opt["reduction_pct"])),
                   "recommended_CL": rec["CL"] if rec else math.nan,
                   "achieved_pct": achieved, "ratio": float(np.divide(achieved, opt["reduction_pct"])),
                   "predicted_pct": p["reduction_pct"] if p else math.nan,
                   "predicted_alpha": p["alpha"] if p else math.nan}
    table3_true = {k: r["CD_error_pct"] for k, r in t.get("table3_true", {}).items()}
    best_true = None
    if t["best_true"] is not None:
        bt = dict(t["best_true"])
        near = min(t["optimum"], key=lambda key: abs(float(key) - bt["CL"]), default=None)
        bt["CLt"] = None if near is None else float(near)
        bt["ratio"] = (math.nan if near is None
                       else float(np.divide(bt["reduction_pct"], t["optimum"][near]["reduction_pct"])))
        best_true = bt
    return {"eps_true": t["eps_true"], "eps": eps, "eps_error": math.nan if eps is None else eps - t["eps_true"],
            "optimum": rows, "best_true": best_true, "table3_CD_error_pct": table3_true}


# --- the figures

def _save(fig: Figure, path: Path) -> str:
    fig.savefig(path, dpi=DPI)
    return path.name


def _fig12(run: Run, polar: JigPolar, table3: dict[str, dict] | None, path: Path) -> str:
    """Fig. 12: jig sweep and its polar fit, wandering samples, optimisation samples (CD vs CL)."""
    fig = Figure(figsize=(7.5, 5.2), layout="constrained")
    ax = fig.add_subplot()
    by = {ph: [s for s in run.samples if s["phase"] == ph] for ph in ("wandering", "optimisation")}
    if by["wandering"]:
        ax.scatter([s["CL"] for s in by["wandering"]], [s["CD"] for s in by["wandering"]], s=14, c="tab:blue",
                   alpha=0.6, label=f"wandering ({len(by['wandering'])})")
    if by["optimisation"]:
        ax.scatter([s["CL"] for s in by["optimisation"]], [s["CD"] for s in by["optimisation"]], s=40,
                   marker="D", facecolors="none", edgecolors="tab:green", linewidths=1.4,
                   label=f"optimisation ({len(by['optimisation'])})")
    pts = run.baseline["points"]
    ax.scatter([p["CL"] for p in pts], [p["CD"] for p in pts], s=28, c="tab:orange", zorder=3,
               label=f"jig sweep ({len(pts)}, eps {run.baseline['eps']:+.2f}°)")
    cl = np.linspace(*polar.CL_range, 400)
    ax.plot(cl, polar(cl), c="tab:orange", label=f"jig polar fit (degree {polar.degree})")
    paper_cl = np.array(sorted(PAPER_TABLE3))
    paper_jig = np.array([PAPER_TABLE3[c][0] / (1 - PAPER_TABLE3[c][3] / 100) for c in paper_cl])
    ax.scatter(paper_cl, paper_jig, marker="x", c="k", s=40, zorder=4,
               label="paper jig CD at CLt (Table III: CD / (1 − reduction))")
    if table3:
        ax.scatter([r["CL"] for r in table3.values()], [r["CD"] for r in table3.values()], marker="*", s=110,
                   c="tab:red", zorder=4, label="model's predicted optima (Table III)")
    ax.set(xlabel="lift coefficient $C_L$ [-]", ylabel="drag coefficient $C_D$ [-]",
           title=f"Fig. 12: jig baseline and explored performance, run {run.info['id']}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _fig13(groups: dict[float, list[dict]], polar: JigPolar | None, path: Path) -> str:
    """Fig. 13: per optimisation iteration, measured and predicted CL, CD and the L/D gain over the jig."""
    ss = [s for g in groups.values() for s in g]
    ss.sort(key=lambda s: s["i"])
    it = np.arange(1, len(ss) + 1)
    CL, CD = np.array([s["CL"] for s in ss]), np.array([s["CD"] for s in ss])
    CL_se, CD_se = np.array([s["CL_se"] for s in ss]), np.array([s["CD_se"] for s in ss])
    CLt = np.array([s["CLt"] for s in ss], float)
    pred = np.array([s["prediction"] if s["prediction"] is not None else [np.nan, np.nan] for s in ss])
    fig = Figure(figsize=(8, 8.5), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    edges = np.r_[it - 0.5, it[-1] + 0.5]
    ax1.stairs(CLt, edges, color="k", baseline=None, label="$C_{L_t}$")
    ax1.fill_between(edges, np.r_[CLt, CLt[-1]] - CL_BAND, np.r_[CLt, CLt[-1]] + CL_BAND, step="post",
                     color="0.8", alpha=0.6, label=f"$C_{{L_t}}$ ± {CL_BAND}")
    ax1.errorbar(it, CL, yerr=CL_se, fmt="o", c="tab:blue", capsize=2, label="measured (± s.e.)")
    ax1.plot(it, pred[:, 0], "s", mfc="none", c="tab:red", label="model prediction")
    ax1.set_ylabel("$C_L$ [-]")
    ax2.errorbar(it, CD, yerr=CD_se, fmt="o", c="tab:blue", capsize=2, label="measured (± s.e.)")
    ax2.plot(it, pred[:, 1], "s", mfc="none", c="tab:red", label="model prediction")
    ax2.plot(it, _jig(polar, CL), "_", ms=14, mew=2, c="tab:orange", label="jig polar at the measured $C_L$")
    ax2.set_ylabel("$C_D$ [-]")
    ax3.axhline(0.0, c="k", lw=0.8)
    ax3.plot(it, 100.0 * (_jig(polar, CL) / CD - 1.0), "o", c="tab:blue", label="measured")
    ax3.plot(it, 100.0 * (_jig(polar, pred[:, 0]) / pred[:, 1] - 1.0), "s", mfc="none", c="tab:red",
             label="model prediction")
    for c, (_, _, red) in PAPER_BEST.items():
        if np.any(np.isclose(CLt, c)):
            ax3.axhline(100.0 / (1 - red / 100) - 100.0, c="k", ls=":",
                        label=f"paper's best at $C_{{L_t}}$ {c} (§VI-C: {red}% less drag)")
    ax3.set(xlabel="optimisation iteration", ylabel="L/D gain over the jig at the same $C_L$ [%]")
    for ax in (ax1, ax2, ax3):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    ax1.set_title("Fig. 13: online optimisation, measured and predicted")
    return _save(fig, path)


def _shape_axes(ax, domain: Domain) -> None:
    ax.axhline(domain.z_max, c="0.5", ls="--", lw=0.8)
    ax.axhline(-domain.z_max, c="0.5", ls="--", lw=0.8, label=f"TE limit ±{domain.z_max:g} mm")
    ax.set(xlabel="spanwise station y [m]", ylabel="TE displacement z [mm]", xlim=(0, SPAN_M))
    ax.grid(alpha=0.3)


def _fig14(run: Run, best: dict[str, dict], groups: dict[float, list[dict]], recommended: dict[str, dict],
           truth: dict | None, path: Path) -> str:
    """Fig. 14: the best measured sample's shape per CLt: z(y) from u, z_ref and the measured z; the
    recommended shape and the plant's true optimum where known."""
    fig = Figure(figsize=(7.5, 3.8 * len(best)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(best), 1, squeeze=False)[:, 0])
    y, ys = np.linspace(0.0, SPAN_M, 300), actuator_y()
    for ax, (key, b) in zip(axes, best.items(), strict=True):
        s = next(s for s in groups[b["CLt"]] if s["i"] == b["i"])
        ax.plot(y, z_of_u(np.array(s["u_cmd"]), y), c="tab:blue", label="virtual shape z(y) from u (eq. 2)")
        ax.plot(ys, s["z_ref"], "o", c="tab:blue", mfc="none", label="$z_{ref}$ at the actuators")
        if s["z_meas"] is not None:
            ax.plot(ys, s["z_meas"], "x", c="tab:red", ms=8, label="measured z (vision)")
        rec = recommended.get(key)
        if rec is not None:
            ax.plot(y, z_of_u(np.array(rec["u"]), y), c="tab:green", ls="--",
                    label=f"recommended ({rec['method']}): α {rec['alpha']:+.2f}°")
        opt = (truth or {}).get("optimum", {}).get(key)
        if opt is not None:
            ax.plot(y, z_of_u(np.array(opt["u"]), y), c="k", ls=":", label="the plant's true optimum")
        _shape_axes(ax, run.domain)
        red = "n/a" if math.isnan(b["reduction_pct"]) else f"{b['reduction_pct']:.1f}%"
        title = (f"Fig. 14: best at $C_{{L_t}}$ {key} (iteration {b['iteration']}): $C_L$ {b['CL']:.3f}, "
                 f"$C_D$ {b['CD']:.5f}, L/D {b['LD']:.2f}, drag reduction {red}")
        paper = PAPER_BEST.get(round(b["CLt"], 6))
        if paper:
            title += f"\npaper (iteration 12): $C_L$ {paper[0]}, L/D {paper[1]}, drag reduction {paper[2]}%"
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=8)
    return _save(fig, path)


def _zero_summary(zeros: list[dict]) -> dict | None:
    """The wind-off zeros: how many, their first and last readings and the drift of the line through them
    (through the last launch's, for a run taken up by `dsim up --resume`: its balance was started afresh)."""
    if not zeros:
        return None
    drift = ZeroDrift(3)
    for z in zeros:
        if z.get("launch") == zeros[-1].get("launch"):
            drift.add(z["t"], z["F"])
    return {"count": len(zeros), "F_first": zeros[0]["F"], "F_last": zeros[-1]["F"],
            "span_s": zeros[-1]["t"] - zeros[0]["t"], "rate_per_s": drift.rate().tolist(),
            "launches": len({z.get("launch") for z in zeros})}


def _fig_zero(zeros: list[dict], samples: list[dict], path: Path) -> str:
    """The balance's wind-off zeros of Fx and Fy over the run, with the zero each sample had taken off."""
    t0 = zeros[0]["t"]
    tz = (np.array([z["t"] for z in zeros]) - t0) / 60
    F, se = np.array([z["F"] for z in zeros]), np.array([z["F_se"] for z in zeros])
    used = [s for s in samples if s.get("F_zero") is not None and s.get("t_average") is not None]
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("Fx", "Fy"), strict=True)):
        ax.errorbar(tz, F[:, k], yerr=se[:, k], fmt="o", c="tab:blue", label="wind-off zero (± standard error)")
        if used:
            ax.plot([(s["t_average"] - t0) / 60 for s in used], [s["F_zero"][k] for s in used], ".", ms=3,
                    c="tab:orange", label="zero taken off each sample")
        ax.set(ylabel=f"{name} [N]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_title("Balance zero over the run (wind-off zeros)")
    axes[1].set_xlabel("time since the first zero [min]")
    return _save(fig, path)


def _fig16(training: list[dict], path: Path) -> str:
    """Fig. 16: training and validation RMSE of CL and CD over model versions."""
    v = np.array([r["version"] for r in training])
    tr = np.array([[np.nan if x is None else x for x in r["rmse_train"]] for r in training], float)
    va = np.array([[np.nan if x is None else x for x in r["rmse_val"]] for r in training], float)
    fig = Figure(figsize=(7.5, 6.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for m, (ax, name) in enumerate(zip(axes, ("CL", "CD"), strict=True)):
        ax.plot(v, tr[:, m], ".-", c="tab:blue", label="training")
        ax.plot(v, va[:, m], ".-", c="tab:red", label="validation")
        ax.axhline(PAPER_TABLE2[name][0], c="k", ls=":", label="paper's final validation RMSE (Table II)")
        ax.set(ylabel=f"RMSE of $C_{name[1]}$ [-]", yscale="log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[0].set_title("Fig. 16: onboard model training evolution")
    axes[1].set_xlabel("model version (one training iteration of 25 epochs each)")
    return _save(fig, path)


def _fig17(table3: dict[str, dict], domain: Domain, truth: dict | None, path: Path) -> str:
    """Fig. 17: the final model's predicted optimal shapes z(y) for each CLt."""
    fig = Figure(figsize=(7.5, 4.8), layout="constrained")
    ax = fig.add_subplot()
    y, ys = np.linspace(0.0, SPAN_M, 300), actuator_y()
    for k, (key, r) in enumerate(table3.items()):
        c = f"C{k}"  # the colour cycle
        red = "n/a" if math.isnan(r["reduction_pct"]) else f"{r['reduction_pct']:.1f}%"
        ax.plot(y, z_of_u(np.array(r["u"]), y), c=c,
                label=f"$C_{{L_t}}$ {key}: α {r['alpha']:+.2f}°, $C_D$ {r['CD']:.5f}, reduction {red}")
        ax.plot(ys, r["z"], "o", c=c, ms=4)
        opt = (truth or {}).get("optimum", {}).get(key)
        if opt is not None:
            ax.plot(y, z_of_u(np.array(opt["u"]), y), c=c, ls=":", label=f"plant's true optimum, {key}")
    _shape_axes(ax, domain)
    ax.set_title("Fig. 17: predicted optimal shapes (dots: actuator stations)")
    ax.legend(fontsize=7)
    return _save(fig, path)


# --- the report

def _f(v: Any, fmt: str) -> str:
    """v formatted, or "n/a" if missing or not finite."""
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _settings(p: Phase) -> str:
    if p.kind == "baseline":
        return f"psi {p.psi[0]:g} … {p.psi[-1]:g}° ({len(p.psi)} angles)"
    if p.kind == "misalignment":
        return f"alpha0_theory {p.alpha0_theory:g}°"
    if p.kind == "wandering":
        return f"seed {p.seed}, fraction {p.fraction:g}" + (", explicit bounds" if p.bounds else "")
    return f"CLt {p.CLt:g}"


def _clean(v: Any) -> Any:
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(v) else None
    return v


def write_report(run_dir: str | Path, CLts: Sequence[float] = TABLE3_CLTS) -> dict:
    """Write report.md, summary.json and the figures (§VI) into run_dir; returns the summary.

    CLts: the targets of Table III / Fig. 17 (the final model's recommendation at each)."""
    run = load_run(run_dir)
    d = run.dir
    polar = _polar(run)
    groups = _optimisation(run)
    rep = replay(run)
    method = final_method(run, rep)
    best = _best(groups, polar, None if method is None else method.predict)
    recommended = _recommended(run, polar)
    eps = run.misalignment["eps"] if run.misalignment else (run.baseline["eps"] if run.baseline else None)
    table2 = None if run.model is None else _table2(run.model, rep, run.domain)
    table3 = None if method is None else _table3(method, run.domain, polar, CLts)
    truth = _truth(run, best, table3, eps)
    figures: list[str] = []
    for name, ready, draw in (
            ("fig12_polar.png", polar is not None, lambda p: _fig12(run, polar, table3, p)),
            ("fig13_iterations.png", bool(groups), lambda p: _fig13(groups, polar, p)),
            ("fig14_best_shape.png", bool(best), lambda p: _fig14(run, best, groups, recommended, truth, p)),
            ("fig16_rmse.png", bool(run.training), lambda p: _fig16(run.training, p)),
            ("fig_zero_drift.png", bool(run.zeros), lambda p: _fig_zero(run.zeros, run.samples, p)),
            ("fig17_predicted_shapes.png", bool(table3), lambda p: _fig17(table3, run.domain, truth, p))):
        if ready:
            figures.append(draw(d / name))
    samples_t = [s["t"] - s["duration_s"] for s in run.samples] + [s["t"] for s in run.samples]
    summary = _clean({
        "id": run.info["id"], "started": run.info["started"], "session": run.info.get("session"),
        "samples": {ph: sum(s["phase"] == ph for s in run.samples) for ph in PHASES},
        "duration_s": max(samples_t) - min(samples_t) if samples_t else None,
        "eps": eps, "misalignment": run.misalignment, "zeros": _zero_summary(run.zeros),
        "polar": None if polar is None else {"degree": polar.degree, "rms": polar.rms, "CL_range": polar.CL_range,
                                             "points": len(run.baseline["points"])},
        "method": run.method, "recommended": recommended, "best": best, "table2": table2, "table3": table3,
        "truth": truth, "figures": figures})
    (d / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    (d / "report.md").write_text(_markdown(run, summary, figures))
    return summary


def _markdown(run: Run, s: dict, figures: list[str]) -> str:
    """report.md from the summary (numbers as in summary.json)."""
    md = [f"# Run {s['id']}", "",
          f"Started {s['started']}" + (f", session {s['session']}" if s["session"] else "")
          + f"; {sum(s['samples'].values())} samples in {_f(s['duration_s'], '.0f')} s.", "",
          "| phase | settings | planned | measured | time [s] |", "|---|---|---|---|---|"]
    k = 0
    for p, n in zip(run.phases, run.counts, strict=True):
        t = sum(x["duration_s"] for x in run.samples[k:k + n])
        k += n
        md.append(f"| {p.kind} | {_settings(p)} | {p.measures or '–'} | {n if p.measures else '–'} | "
                  f"{f'{t:.0f}' if p.measures else '–'} |")
    md += ["", "## Turntable misalignment (Algorithm 2)", ""]
    m = s["misalignment"]
    md.append("not run" if m is None else
              f"eps = {m['eps']:+.4f}° after {m['iterations']} iterations: zero-lift alpha {m['alpha0']:+.3f}° "
              f"(theory {m['alpha0_theory']:+.3f}°, residual {m['residual']:.1e}°), lift slope "
              f"{m['slope']:.4f} /deg.")
    z = s["zeros"]
    if z is not None:
        rate = ", ".join(f"{1e3 * r:+.3f}" for r in z["rate_per_s"])
        md += ["", "## Balance zero (wind-off zeros)", "",
               f"{z['count']} wind-off zeros over {z['span_s'] / 60:.1f} min, first [{', '.join(f'{v:+.3f}' for v in z['F_first'])}], "
               f"last [{', '.join(f'{v:+.3f}' for v in z['F_last'])}] N (Fx, Fy, Mz); "
               + f"drift of the line through {'the last launch' if z['launches'] > 1 else 'them'} [{rate}] mN/s "
               + "(0 where the zeros' scatter could have made it). "
               + "Each sample had the zero of its time, from the zeros before it"
               + (" of its launch (taken up by `dsim up --resume`, the balance was started afresh)"
                  if z["launches"] > 1 else "") + ", taken off before its reduction (reduction.ZeroDrift).",
               "", "![Balance zero over the run](fig_zero_drift.png)"]
    md += ["", "## Baseline and wandering (Fig. 12)", ""]
    pol = s["polar"]
    if pol is None:
        md.append("not run (no baseline.json): no jig polar, so no drag reductions.")
    else:
        md.append(f"Jig polar: Chebyshev fit of degree {pol['degree']} to the sweep's points with CL in "
                  f"{pol['CL_range'][0]:.3f} … {pol['CL_range'][1]:.3f} (rms residual {pol['rms']:.2e}); "
                  f"{s['samples']['wandering']} wandering samples.")
    if "fig12_polar.png" in figures:
        md += ["", "![Fig. 12: jig polar and wandering samples](fig12_polar.png)"]
    md += ["", "## Online optimisation (Figs. 13, 14)", ""]
    if not s["best"]:
        md.append("not run")
    else:
        rated = ("as the final model rates the measured points" if any(b["rated_by"] == "model" for b in s["best"].values())
                 else "of the readings")
        md += [f"Best measured sample per CLt (lowest eq. 3 cost, {rated}); its readings, their drag reduction "
               "against the jig polar at its CL, and the final model's CL and CD there.",
               "", ("| CLt | iterations | best (iteration, sample) | alpha [deg] | CL | CD | abs(CL − CLt) | L/D | "
                    "CD reduction [%] | model CL, CD | paper (§VI-C) |"), "|---|---|---|---|---|---|---|---|---|---|---|"]
        for key, b in s["best"].items():
            paper = PAPER_BEST.get(round(b["CLt"], 6))
            ref = "–" if paper is None else f"CL {paper[0]}, L/D {paper[1]}, {paper[2]}%"
            md.append(f"| {key} | {b['iterations']} | {b['iteration']} (i = {b['i']}) | {_f(b['alpha'], '+.2f')} | "
                      f"{_f(b['CL'], '.4f')} | {_f(b['CD'], '.5f')} | {_f(b['CL_error'], '.4f')} | "
                      f"{_f(b['LD'], '.2f')} | {_f(b['reduction_pct'], '.1f')} | "
                      f"{_f(b['CL_model'], '.4f')}, {_f(b['CD_model'], '.5f')} | {ref} |")
        md += ["", "![Fig. 13: optimisation iterations](fig13_iterations.png)", "",
               "![Fig. 14: best measured shape](fig14_best_shape.png)"]
    md += ["", "## Recommended shape (the run's answer)", ""]
    if not s["recommended"]:
        md.append("none (no optimisation phase finished: no recommendations.jsonl)")
    else:
        md += [(f"At the end of each optimisation phase the run's method ({s['method']}, methods.py) recommends "
                "the optimum of its final model; the model's CL and CD there, and its CD reduction against "
                "the jig polar at CLt."), "",
               "| CLt | method | alpha [deg] | z at the actuators [mm] | model CL | model CD | CD reduction [%] |",
               "|---|---|---|---|---|---|---|"]
        for key, r in s["recommended"].items():
            md.append(f"| {key} | {r['method']} | {r['alpha']:+.2f} | {', '.join(f'{v:+.2f}' for v in r['z'])} | "
                      f"{r['CL_hat']:.4f} | {r['CD_hat']:.5f} | {_f(r['reduction_pct'], '.1f')} |")
    md += ["", "## Onboard model (Fig. 16, Table II)", ""]
    if "fig16_rmse.png" in figures:
        md += ["![Fig. 16: training and validation RMSE](fig16_rmse.png)", ""]
    else:
        md += ["Training: not run (no training.jsonl).", ""]
    t2 = s["table2"]
    if run.model is None:
        md.append("Table II: not run (no model.npz).")
    elif t2 is None:
        md.append("Table II: not available (fewer than 2 samples in the validation fold).")
    else:
        md += [(f"Table II: the paper's offline replay (§VI-D): the training stream replayed into a model of the "
                f"final one's kind that holds {t2['n_val']} samples out ({t2['n_train']} in its training fold), on "
                "those samples. The online model learnt every sample. "
                "NRMSE = RMSE / (max − min of the validation targets)."), "",
               "| output | RMSE [-] | NRMSE [%] | RMSE, training fold [-] | paper RMSE | paper NRMSE [%] |",
               "|---|---|---|---|---|---|"]
        for name in ("CL", "CD", "L/D"):
            r = t2[name]
            md.append(f"| {name} | {_f(r['rmse'], '.4g')} | {_f(r['nrmse_pct'], '.2f')} | "
                      f"{_f(r['rmse_train'], '.4g')} | {r['paper_rmse']:.4g} | {r['paper_nrmse_pct']:.2f} |")
    md += ["", "## Predicted optimal shapes (Fig. 17, Table III)", ""]
    t3 = s["table3"]
    if t3 is None:
        md.append("not run (no model.npz)")
    else:
        md += [(f"Table III: the final model's recommendation at each CLt ({s['method']}); CD reduction "
                "against the jig polar at CLt. Paper values in parentheses."), "",
               "| CLt | CL (pred.) | CD | L/D | alpha [deg] | CD reduction [%] |", "|---|---|---|---|---|---|"]
        for key, r in t3.items():
            cells = [_f(r[name], fmt) + ("" if r["paper"] is None else f" ({r['paper'][name]:{fmt}})")
                     for name, fmt in (("CD", ".5f"), ("LD", ".2f"), ("alpha", "+.2f"), ("reduction_pct", ".1f"))]
            md.append(f"| {key} | {_f(r['CL'], '.4f')} | " + " | ".join(cells) + " |")
        md += ["", "![Fig. 17: predicted optimal shapes](fig17_predicted_shapes.png)"]
    tr = s["truth"]
    if tr is not None:
        md += ["", "## Against the plant's truth (simulated rig)", "",
               (f"eps: estimated {_f(tr['eps'], '+.4f')}°, true {tr['eps_true']:+.4f}°, error "
                f"{_f(tr['eps_error'], '+.4f')}°."), "",
               ("| CLt | true optimum CD | alpha [deg] | true reduction [%] | recommended: true reduction [%] | "
                "recommended / true | best measured, its reading [%] | reading / true | predicted (Table III) [%] | "
                "Table III shape's true CD above the optimum's [%] |"),
               "|---|---|---|---|---|---|---|---|---|---|"]
        for key, r in tr["optimum"].items():
            md.append(f"| {key} | {_f(r['CD'], '.5f')} | {_f(r['alpha'], '+.2f')} | {_f(r['reduction_pct'], '.1f')} | "
                      f"{_f(r['recommended_pct'], '.2f')} | {_f(r['recommended_ratio'], '.2f')} | "
                      f"{_f(r['achieved_pct'], '.1f')} | {_f(r['ratio'], '.2f')} | {_f(r['predicted_pct'], '.1f')} | "
                      f"{_f(tr['table3_CD_error_pct'].get(key), '.2f')} |")
        md += ["", ("Recommended: the plant at the recommended shape and alpha (as the table would be set: "
                    "alpha − eps + eps_true), against the true jig wing at the same CL; best measured: the "
                    "same at the best measured sample's true angle; Table III's shapes are trimmed to CLt "
                    "on the plant.")]
        extra = [k for k in tr["table3_CD_error_pct"] if k not in tr["optimum"]]
        if extra:
            md += ["", "Table III's other shapes, trimmed to their CLt on the plant: true CD above the "
                   "plant's optimum " + ", ".join(f"{_f(tr['table3_CD_error_pct'][k], '.2f')}"
                                                   + (" %" if tr['table3_CD_error_pct'][k] is not None else "")
                                                   + f" at {k}" for k in extra)
                   + "."]
        bt = tr["best_true"]
        if bt is not None:
            md += ["", f"The plant's truth at the best measured sample: CL {bt['CL']:.4f}, CD {bt['CD']:.5f}, drag "
                       f"reduction {bt['reduction_pct']:.1f}%"
                   + ("" if bt["CLt"] is None else
                      f", {_f(bt['ratio'], '.2f')} of the true optimum's at CLt {bt['CLt']:g}") + "."]
    return "\n".join(md) + "\n"
