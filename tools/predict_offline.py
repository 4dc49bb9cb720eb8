#!/usr/bin/env python3
"""Predict the optimal shape, alpha and CD for target CLs from measured samples (paper §VI-D).

    python tools/predict_offline.py SOURCE [--CLt 0.35 0.5 0.65 0.8] [--preset physical | --truth] [--json]
    python tools/predict_offline.py RUN_DIR --truth --ideal HOSTS   # the same, trained on the rig's truth

The online training is replayed off-line (processes/optimiser/offline.py): the samples are fed one by one
to the replay buffer and the onboard model as the trainer does, 25% kept for validation, and the
optimiser's search runs on the trained model for each CLt. SOURCE is
- an MCAP recording (`dsim record`): the messages of its `opt.sample` channel, [i, alpha, u1..u5, CL, CD]
  each, in order, each id i once: exactly what the trainer learnt (the domain: the default one);
- or a run directory of the optimiser (runs/<id>/): the wandering and optimisation samples of its
  samples.jsonl (alpha, u_cmd, CL, CD), after the baseline points of its baseline.json that lie inside
  the domain. The baseline lines of samples.jsonl were reduced before the misalignment was known
  (eps = 0): baseline.json holds them reduced again with the estimate, as the trainer was taught them.
  The domain comes from run.json. Where the run took wind-off zeros (zeros.jsonl), every reading is
  reduced again with the balance's drift through all of them (`rezero`; --zeros online: as recorded).
With data from the simulated rig (--truth, or any --preset), each prediction is compared with the
plant's true optimum at that CLt (processes/windtunnel/optimum.py, as tools/reference_optimum.py): the
true CD of the predicted shape (the plant trimmed to CLt with the predicted z) against the optimum's,
and the model's CD against it, in %. V and rho of that comparison: the samples' mean (run directory:
their V and rho; recording: its tunnel.V and tunnel.rho), else 15 m/s and 1.225 kg/m³, unless given.

--ideal HOSTS (a run directory of the simulated rig) replaces every sample's readings by the plant's truth
at its true angle and commanded shape: the difference to the run without it is what the measurement's
errors (the balance's scatter and drift, the misalignment estimate) cost the prediction.

Prints one JSON object with --json (the RMSE history included), else a summary; progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dsim.recording import Recording  # noqa: E402
from processes.optimiser.domain import Domain  # noqa: E402
from processes.optimiser.offline import PAPER_MODEL, predict_optima, replay_training  # noqa: E402
from processes.optimiser.reduction import AREA_M2, ZeroDrift, coefficients  # noqa: E402
from processes.windtunnel.liftingline import LiftingLineError  # noqa: E402
from processes.windtunnel.optimum import reference  # noqa: E402
from processes.windtunnel.plant import DEFAULT_PRESET, PRESETS, Plant, TrimError  # noqa: E402

SAMPLE_CHANNEL = "opt.sample"
TRAINING_PHASES = ("wandering", "optimisation")  # the phases of samples.jsonl taught as recorded
CLTS = (0.35, 0.50, 0.65, 0.80)
V_DEFAULT, RHO_DEFAULT = 15.0, 1.225


@dataclass
class Source:
    x: np.ndarray  # (n, dim) physical
    y: np.ndarray  # (n, 2) [CL, CD]
    domain: Domain
    counts: dict[str, int]  # samples per origin
    V: float | None  # mean airspeed and density of the samples, where the source has them
    rho: float | None
    psi: np.ndarray | None = None  # (n,) table angle of each sample, deg (a run directory's; not a recording's)


def say(msg: str) -> None:
    print(f"[predict_offline] {msg}", file=sys.stderr, flush=True)


def read_recording(path: Path) -> Source:
    """The opt.sample messages of an MCAP recording (and the mean of its tunnel.V, tunnel.rho)."""
    rec = Recording(str(path))
    rows, flow = [], {"tunnel.V": [], "tunnel.rho": []}
    for channel, message in rec.messages():
        if channel.topic == SAMPLE_CHANNEL:
            rows.append(rec.value(channel, message))
        elif channel.topic in flow:
            flow[channel.topic].append(rec.value(channel, message))
    if not rows:
        raise ValueError(f"{path}: no {SAMPLE_CHANNEL} messages")
    v = np.array(rows, float)
    _, first = np.unique(v[:, 0], return_index=True)  # each id once: a resumed run teaches its samples again
    v = v[np.sort(first), 1:]
    domain = Domain(q=v.shape[1] - 3)
    V, rho = (float(np.mean(a)) if a else None for a in flow.values())
    return Source(v[:, :-2], v[:, -2:], domain, {SAMPLE_CHANNEL: len(v)}, V, rho)


def read_run(path: Path, zeros: str = "all") -> Source:
    """The samples the trainer of the run at `path` was taught (see the module doc); zeros "all": their
    readings reduced again with the drift of all of the run's wind-off zeros (`rezero`), "online": as
    recorded."""
    if zeros not in ("all", "online"):
        raise ValueError(f"zeros must be 'all' or 'online', got {zeros!r}")
    run_json, baseline_json = path / "run.json", path / "baseline.json"
    domain, run = Domain(), {}
    if run_json.exists():
        run = json.loads(run_json.read_text())
        d = run["domain"]
        domain = Domain(tuple(d["alpha"]), tuple(d["u"]), int(d["q"]), float(d["z_max"]))
    records = [json.loads(line) for line in (path / "samples.jsonl").read_text().splitlines() if line.strip()]
    baseline = json.loads(baseline_json.read_text()) if baseline_json.exists() else {"points": []}
    points, rezeroed = baseline["points"], 0
    zero_lines = (path / "zeros.jsonl").read_text().splitlines() if (path / "zeros.jsonl").exists() else []
    if zeros == "all" and zero_lines and "eps" in baseline and all(REZERO_FIELDS <= s.keys() for s in records):
        records = rezero(records, [json.loads(line) for line in zero_lines if line.strip()], baseline["eps"],
                         float(run.get("area_m2", AREA_M2)))
        points = [{"psi": s["psi"], "alpha": s["alpha"], "CL": s["CL"], "CD": s["CD"]}
                  for s in records if s["phase"] == "baseline"]
        rezeroed = len(records)
    points = [p for p in points if domain.alpha[0] <= p["alpha"] <= domain.alpha[1]]
    taught = [s for s in records if s["phase"] in TRAINING_PHASES]
    x = [[p["alpha"]] + [0.0] * domain.q for p in points] + [[s["alpha"], *s["u_cmd"]] for s in taught]
    y = [[p["CL"], p["CD"]] for p in points + taught]
    if not x:
        raise ValueError(f"{path}: no baseline points in the domain and no {' or '.join(TRAINING_PHASES)} samples")
    counts = {"baseline": len(points)} | {ph: sum(s["phase"] == ph for s in records) for ph in TRAINING_PHASES}
    counts["not taught"] = len(records) - len(taught)  # the sweep as first reduced, and any other phase
    counts |= {"re-zeroed": rezeroed} if rezeroed else {}
    V, rho = (float(np.mean([s[k] for s in taught])) if taught and all(k in s for s in taught) else None
              for k in ("V", "rho"))
    psi = [p["psi"] for p in points] + [s["psi"] for s in taught]
    return Source(np.array(x, float), np.array(y, float), domain, counts, V, rho, np.array(psi, float))


REZERO_FIELDS = {"phase", "psi", "alpha", "F", "F_zero", "t_average", "q"}  # what `rezero` needs of a sample


def rezero(records: list[dict], zeros: list[dict], eps: float, area: float) -> list[dict]:
    """The records with CL and CD reduced again (reduction.coefficients) from their raw readings (F + F_zero)
    less the balance's zero at their time by a ZeroDrift of all of the run's wind-off zeros: online, each
    sample had only the zeros before it, so until the third the drift was a mean, and after it a line
    extrapolated (the 2026-12-24 protocol, 30 s averages and a zero every 11 minutes: CD up to 0.0013 off).
    Baseline samples get alpha = psi + eps, as the misalignment estimate eps re-reduced them. A run taken up
    by a new launch (`dsim up --resume`) has a drift of its own for each launch's zeros and samples."""
    launches = [z.get("launch") for z in zeros]
    drifts = {}
    for z, launch in zip(zeros, launches):
        drifts.setdefault(launch, ZeroDrift(3)).add(z["t"], z["F"])
    out = []
    for s in records:
        # the launch of the last zero before the sample (the first zero's, for a sample before any)
        k = max([j for j, z in enumerate(zeros) if z.get("before_sample", 0) <= s.get("i", 0)], default=0)
        drift = drifts.get(launches[k] if zeros else None, ZeroDrift(3))
        F = np.add(s["F"], s["F_zero"]) - drift.offset(s["t_average"])
        alpha = s["psi"] + eps if s["phase"] == "baseline" else s["alpha"]
        CL, CD = coefficients(F[0], F[1], alpha, s["q"], area)
        out.append(s | {"alpha": alpha, "CL": float(CL), "CD": float(CD), "F": F.tolist()})
    return out


def ideal(src: Source, hosts: str, V: float, rho: float) -> Source:
    """The same samples with the simulated rig's truth for their readings: the plant of the hosts file at the
    true angle (psi + its eps_true) and the commanded shape, at V and rho (the comparison's). Training on it
    shows what the balance's errors and the misalignment estimate cost the prediction. Samples where the
    plant has no solution (past stall) are dropped."""
    from tools.compare_truth import sim_truth  # here: that tool imports the report, matplotlib (0.7 s)
    if src.psi is None:
        raise ValueError("--ideal needs a run directory (a recording has no table angles)")
    found = sim_truth(hosts)
    if found is None:
        raise ValueError(f"{hosts}: not a simulated rig (no windtunnel, or a real turntable)")
    plant, eps_true = found
    keep, y = [], []
    for i, (x, psi) in enumerate(zip(src.x, src.psi)):
        try:
            a = plant.evaluate(psi + eps_true, src.domain.z(x), V, rho)
        except (LiftingLineError, np.linalg.LinAlgError):
            continue
        keep.append(i)
        y.append([a.CL, a.CD])
    counts = src.counts | {"ideal: no plant solution": len(src.x) - len(keep)}
    return Source(src.x[keep], np.array(y), src.domain, counts, V, rho, src.psi[keep])


def write_run(path: Path, x: np.ndarray, y: np.ndarray, phases: list[str], domain: Domain,
              eps: float = 0.0, V: float = V_DEFAULT, rho: float = RHO_DEFAULT) -> None:
    """A run directory as the optimiser records one (the fields `read_run` uses), from true samples.

    Every sample's table angle psi is its alpha - eps. Baseline samples go to samples.jsonl as reduced before
    the misalignment eps was known (alpha = psi, lift and drag rotated by eps into each other) and to
    baseline.json reduced with it (as given)."""
    path.mkdir(parents=True, exist_ok=True)
    domain_d = {"alpha": list(domain.alpha), "u": list(domain.u), "q": domain.q, "z_max": domain.z_max}
    (path / "run.json").write_text(json.dumps({"domain": domain_d}) + "\n")
    c, s = math.cos(math.radians(eps)), math.sin(math.radians(eps))
    points, lines = [], []
    for i, (xi, (CL, CD), phase) in enumerate(zip(np.asarray(x, float), np.asarray(y, float), phases)):
        record = {"i": i, "phase": phase, "psi": float(xi[0]) - eps, "alpha": float(xi[0]), "u_cmd": xi[1:].tolist(),
                  "CL": float(CL), "CD": float(CD), "eps": eps, "V": V, "rho": rho}
        if phase == "baseline":
            points.append({"psi": float(xi[0]) - eps, "alpha": float(xi[0]), "CL": float(CL), "CD": float(CD)})
            record |= {"alpha": float(xi[0]) - eps, "CL": CL * c + CD * s, "CD": CD * c - CL * s, "eps": 0.0}
        lines.append(json.dumps(record))
    (path / "samples.jsonl").write_text("\n".join(lines) + "\n")
    (path / "baseline.json").write_text(json.dumps({"eps": eps, "points": points}) + "\n")


def against_truth(optima: list[dict], domain: Domain, plant: Plant, V: float, rho: float,
                  references: dict[float, dict] | None = None) -> None:
    """Add the plant's true optimum at each CLt and the true CD of each predicted shape to `optima`.

    references: the true optima of this plant at V and rho already found, by CLt (optimum.reference's
    dicts); those it finds are added, so that a caller comparing many predictions searches each CLt once."""
    references = {} if references is None else references
    for o in optima:
        ref = references.get(o["CLt"])
        if ref is None:
            say(f"true optimum at CLt {o['CLt']:.2f}")
            ref = references[o["CLt"]] = reference(plant, o["CLt"], domain.z_max, V, rho)
        z = np.array(o["z"])
        o["truth"] = {"CD_opt": ref["CD_opt"], "alpha_opt": ref["alpha"], "u_opt": ref["u"], "CD_jig": ref["CD_jig"],
                      "reduction_opt_pct": ref["reduction_pct"]}
        try:
            commanded = plant.evaluate(o["alpha"], z, V, rho)  # what commanding the prediction gives
            trimmed = plant.trim(o["CLt"], z, V, rho, alpha0=o["alpha"])
        except (TrimError, LiftingLineError, np.linalg.LinAlgError) as exc:
            o["truth"]["error"] = f"{type(exc).__name__}: {exc}"
            continue
        o["truth"] |= {"CL_commanded": commanded.CL, "CD_commanded": commanded.CD, "CD": trimmed.CD,
                       "alpha": trimmed.alpha,
                       "CD_error_pct": 100.0 * (trimmed.CD / ref["CD_opt"] - 1.0),
                       "CD_hat_error_pct": 100.0 * (o["CD_hat"] / ref["CD_opt"] - 1.0),
                       "reduction_pct": 100.0 * (1.0 - trimmed.CD / ref["CD_jig"])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path, help="an MCAP recording or a run directory")
    ap.add_argument("--CLt", type=float, nargs="+", default=list(CLTS), help="target lift coefficients")
    ap.add_argument("--truth", action="store_true", help="compare with the simulated plant's true optima")
    ap.add_argument("--preset", choices=list(PRESETS), help=f"the plant preset of the truth (implies --truth; "
                    f"default {DEFAULT_PRESET})")
    ap.add_argument("--V", type=float, help="airspeed of the truth, m/s (default: the samples')")
    ap.add_argument("--rho", type=float, help="density of the truth, kg/m³ (default: the samples')")
    ap.add_argument("--paper-model", action="store_true",
                    help="the paper's networks alone (no polynomial trend, radii one neuron spacing)")
    ap.add_argument("--sizes", type=int, nargs=2, default=[500, 940], metavar=("CL", "CD"),
                    help="neurons of the CL and CD networks")
    ap.add_argument("--validation", type=float, default=0.25, help="validation fraction")
    ap.add_argument("--ideal", metavar="HOSTS", help="train on the simulated rig's truth instead of the readings "
                    "(the plant and eps_true of this hosts file; a run directory only)")
    ap.add_argument("--zeros", choices=("all", "online"), default="all",
                    help="a run directory's balance zero: the drift of all of its wind-off zeros (default), or as "
                         "the optimiser had it online, from the zeros before each sample")
    ap.add_argument("--seed", type=int, default=0, help="model, buffer folds and search")
    ap.add_argument("--json", action="store_true", help="one JSON object")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        src = read_run(args.source, args.zeros) if args.source.is_dir() else read_recording(args.source)
        V = args.V or src.V or V_DEFAULT
        rho = args.rho or src.rho or RHO_DEFAULT
        if args.ideal:
            src = ideal(src, args.ideal, V, rho)
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {args.source}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    say(f"{len(src.x)} samples ({src.counts}): replaying the training")
    model, buffer, history = replay_training((src.x, src.y), src.domain, tuple(args.sizes), args.seed,
                                             args.validation, **(PAPER_MODEL if args.paper_model else {}))
    if not history:
        print(f"error: {len(src.x)} samples are too few to train", file=sys.stderr)
        return 2
    last = history[-1]
    width = np.ptp(buffer.y, axis=0)  # Table II: RMSE / the output's range
    nrmse = None if last["rmse_val"] is None else (100.0 * np.array(last["rmse_val"]) / width).tolist()
    say(f"trained {len(history)} iterations: validation RMSE {last['rmse_val']} (NRMSE {nrmse} %); searching")
    optima = predict_optima(model, src.domain, args.CLt, args.seed)
    preset = args.preset or (DEFAULT_PRESET if args.truth else None)
    if preset is not None:
        against_truth(optima, src.domain, Plant(preset=preset), V, rho)
    report = {"source": str(args.source), "ideal": args.ideal, "samples": len(src.x), "counts": src.counts,
              "sizes": args.sizes,
              "seed": args.seed, "validation_fraction": args.validation, "final": last, "nrmse_val_pct": nrmse,
              "optima": optima, "truth": None if preset is None else {"preset": preset, "V": V, "rho": rho},
              "history": history, "wall_s": round(time.perf_counter() - t0, 2)}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{len(src.x)} samples {src.counts}, {len(history)} iterations; validation RMSE CL, CD "
          f"{last['rmse_val']} (NRMSE {nrmse} %)")
    for o in optima:
        line = (f"CLt {o['CLt']:.2f}: alpha {o['alpha']:+.2f} deg  CL^ {o['CL_hat']:.4f}  CD^ {o['CD_hat']:.5f}  "
                f"u {np.round(o['u'], 2).tolist()} mm")
        t = o.get("truth")
        if t and "CD" in t:
            line += (f"\n  truth: CD of this shape {t['CD']:.5f} at alpha {t['alpha']:+.2f}, optimum {t['CD_opt']:.5f}"
                     f" at {t['alpha_opt']:+.2f}: {t['CD_error_pct']:+.2f} % (model's CD {t['CD_hat_error_pct']:+.2f} %"
                     f"), saving {t['reduction_pct']:.2f} % of {t['reduction_opt_pct']:.2f} %")
        elif t:
            line += f"\n  truth: {t['error']}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
