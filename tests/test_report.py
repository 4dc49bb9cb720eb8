"""The run report (paper §VI, Figs. 12–17, Tables II, III) on a synthetic run directory from the plant."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from processes.balance.frame import to_balance
from processes.optimiser.cost import J
from processes.optimiser.domain import Domain
from processes.optimiser.reduction import AREA_M2, JigPolar, coefficients, dynamic_pressure
from processes.optimiser.offline import replay_training
from processes.optimiser.methods import GaussianProcess
from processes.optimiser.report import (PAPER_TABLE3, best_index, final_method, held_out_model, load_run, replay,
                                        write_report)
from processes.optimiser.search import search
from processes.optimiser.wander import wander
from processes.trainer.buffer import ReplayBuffer
from processes.trainer.rbf import OnboardModel
from processes.windtunnel.optimum import reference
from processes.windtunnel.plant import Plant
from tools.report import main as report_main

EPS_TRUE, EPS_HAT = 0.30, 0.27  # deg: the table's misalignment and its estimate
V, RHO = 15.0, 1.225
Q = float(dynamic_pressure(V, RHO))
PSI = np.arange(-18.0, 10.1, 2.0)
MATRIX = {"name": "test", "settle_s": 0.0, "average_s": 0.1,
          "phases": [{"baseline": {"psi": {"from": -18, "to": 10, "step": 2}}}, {"misalignment": None},
                     {"wandering": {"samples": 40, "seed": 1}}, {"optimisation": {"CLt": 0.65, "samples": 5}}]}
FIGURES = ("fig12_polar.png", "fig13_iterations.png", "fig14_best_shape.png", "fig16_rmse.png",
           "fig17_predicted_shapes.png")
CLTS = (0.35, 0.50, 0.65, 0.80)


class Rig:
    """The plant measured with a misaligned table and balance noise, recorded as the optimiser does."""

    def __init__(self, domain: Domain, seed: int = 0) -> None:
        self.plant, self.domain, self.rng = Plant(), domain, np.random.default_rng(seed)
        self.samples: list[dict] = []
        self.stream: list[np.ndarray] = []  # what the trainer received: (alpha, u, CL, CD)

    def forces(self, psi: float, z: np.ndarray) -> np.ndarray:
        a = self.plant.evaluate(psi + EPS_TRUE, z, V, RHO)
        Fx, Fy = to_balance(a.lift, a.drag, psi + EPS_TRUE)
        return np.array([Fx, Fy, 0.0]) + self.rng.normal(0.0, [0.02, 0.1, 0.01])

    def measure(self, phase: str, psi_ref: float, u: np.ndarray, eps: float, CLt: float | None = None,
                prediction: list[float] | None = None, version: int | None = None) -> dict:
        z = u @ self.domain.B
        psi = psi_ref + self.rng.normal(0.0, 0.002)
        F = self.forces(psi, z)
        CL, CD = (float(c) for c in coefficients(F[0], F[1], psi + eps, Q, AREA_M2))
        k = len(self.samples)
        s = {"i": k, "phase": phase, "phase_index": sum(x["phase"] == phase for x in self.samples), "CLt": CLt,
             "psi_ref": psi_ref, "alpha_cmd": None if phase == "baseline" else psi_ref + eps, "u_cmd": u.tolist(),
             "z_ref": z.tolist(), "psi": psi, "eps": eps, "alpha": psi + eps, "F": F.tolist(),
             "F_se": [0.005, 0.02, 0.003], "V": V, "rho": RHO, "q": Q, "CL": CL, "CD": CD, "CL_se": 0.002,
             "CD_se": 0.0003, "z_meas": (z + self.rng.normal(0.0, 0.1, 12)).tolist(), "prediction": prediction,
             "model_version": version, "t": 1.7e9 + 2.0 * k, "duration_s": 1.9,
             "t_average": 1.7e9 + 2.0 * k - 0.5}
        self.samples.append(s)
        if phase != "baseline":
            self.stream.append(np.r_[s["alpha"], u, CL, CD])
        return s


def make_run(d: Path) -> dict:
    """A complete run directory (15 baseline, 40 wandering, 5 optimisation samples); returns its pieces."""
    domain = Domain(alpha=(-6.0, 8.0))  # the plant's lifting line does not converge for some shapes near 10°
    rig = Rig(domain)
    for psi in PSI:
        rig.measure("baseline", float(psi), np.zeros(5), 0.0)
    points = []
    for s in rig.samples:
        CL, CD = (float(c) for c in coefficients(s["F"][0], s["F"][1], s["psi"] + EPS_HAT, Q, AREA_M2))
        points.append({"psi": s["psi"], "alpha": s["psi"] + EPS_HAT, "CL": CL, "CD": CD})
        if domain.alpha[0] <= s["psi"] + EPS_HAT <= domain.alpha[1]:
            rig.stream.append(np.r_[s["psi"] + EPS_HAT, np.zeros(5), CL, CD])
    for x in wander(domain, 40, seed=1):
        rig.measure("wandering", float(x[0] - EPS_HAT), x[1:], EPS_HAT)
    model = OnboardModel((40, 60), seed=0)
    data = np.array(rig.stream)
    training = []
    for version in range(1, 9):
        model.train(domain.normalise(data[:, :6]), data[:, 6:])
        r = model.rmse(domain.normalise(data[:, :6]), data[:, 6:]).tolist()
        training.append({"version": version, "trained_on": len(data), "buffer_size": len(data),
                         "rmse_train": r, "rmse_val": [None, None] if version == 1 else [1.3 * v for v in r],
                         "t": 1.7e9 + version})
    for k in range(5):
        res = search(lambda X: model.predict(domain.normalise(X)), 0.65, domain, seed=k)
        rig.measure("optimisation", res.alpha - EPS_HAT, res.u, EPS_HAT, 0.65, [res.CL, res.CD], 8)
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps({
        "id": "test-run", "started": "2025-01-01T00:00:00+00:00", "matrix": MATRIX, "session": "test",
        "domain": {"alpha": list(domain.alpha), "u": list(domain.u), "q": 5, "z_max": 10.0}, "area_m2": AREA_M2}))
    (d / "samples.jsonl").write_text("".join(json.dumps(s) + "\n" for s in rig.samples))
    (d / "baseline.json").write_text(json.dumps({"eps": EPS_HAT, "points": points}))
    (d / "misalignment.json").write_text(json.dumps({"eps": EPS_HAT, "iterations": 30, "alpha0": -6.25,
                                                     "slope": 0.09, "residual": 1e-9, "alpha0_theory": -6.246}))
    (d / "training.jsonl").write_text("".join(json.dumps(r) + "\n" for r in training))
    np.savez(d / "model.npz", **model.to_arrays())
    res = search(lambda X: model.predict(domain.normalise(X)), 0.65, domain, seed=9)
    (d / "recommendations.jsonl").write_text(json.dumps({
        "phase_no": 3, "method": "rbf", "CLt": 0.65, "alpha": res.alpha, "u": res.u.tolist(),
        "z": domain.z(res.x).tolist(), "CL_hat": res.CL, "CD_hat": res.CD}) + "\n")
    return {"samples": rig.samples, "points": points, "stream": np.array(rig.stream), "model": model,
            "domain": domain, "plant": rig.plant}


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> tuple[Path, dict]:
    d = tmp_path_factory.mktemp("runs") / "test-run"
    return d, make_run(d)


@pytest.fixture
def run_dir(template, tmp_path) -> Path:
    return Path(shutil.copytree(template[0], tmp_path / "run"))


@pytest.fixture(scope="module")
def report(template, tmp_path_factory) -> tuple[Path, dict]:
    """The full report, written once (into a copy) with a truth.json."""
    d = Path(shutil.copytree(template[0], tmp_path_factory.mktemp("full") / "run"))
    truth = {"eps_true": EPS_TRUE, "optimum": {"0.65": {"CD": 0.06, "alpha": 1.0, "z": [0.0] * 12, "u": [0.0] * 5,
                                                        "CD_jig": 0.064, "reduction_pct": 6.25}},
             "best_true": {"CL": 0.64, "CD": 0.061, "reduction_pct": 5.0},
             "recommended_true": {"0.65": {"CL": 0.651, "CD": 0.0605, "reduction_pct": 5.5, "CD_trimmed": 0.0606}},
             "table3_true": {"0.65": {"CD_error_pct": 0.8}, "0.8": {"CD_error_pct": None}}}
    (d / "truth.json").write_text(json.dumps(truth))
    return d, write_report(d, CLTS)


def test_every_file_is_written(report):
    d, summary = report
    for name in FIGURES:
        data = (d / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name
    assert list(FIGURES) == summary["figures"]
    assert json.loads((d / "summary.json").read_text()) == summary
    md = (d / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in md  # embedded with a relative link
    for text in ("Table II", "Table III", "Algorithm 2", "Against the plant's truth", "not run"):
        assert (text in md) == (text != "not run"), text


def test_best_sample_is_the_measured_point_the_final_model_rates_lowest(report, template):
    _, summary = report
    samples, points = template[1]["samples"], template[1]["points"]
    model, domain = template[1]["model"], template[1]["domain"]
    opt = [s for s in samples if s["phase"] == "optimisation"]
    p = model.predict(domain.normalise(np.array([[s["alpha"], *s["u_cmd"]] for s in opt])))
    k = int(np.argmin(J(p[:, 0], p[:, 1], 0.65)))
    best = summary["best"]["0.65"]
    assert best["i"] == opt[k]["i"] and best["iteration"] == k + 1 and best["iterations"] == 5
    assert best["rated_by"] == "model" and [best["CL_model"], best["CD_model"]] == pytest.approx(p[k])
    assert best["CL"] == opt[k]["CL"] and best["CD"] == opt[k]["CD"]  # the table shows its readings
    assert best["CL_error"] == pytest.approx(abs(opt[k]["CL"] - 0.65))
    polar = JigPolar.fit([p["CL"] for p in points], [p["CD"] for p in points])
    assert best["reduction_pct"] == pytest.approx(100 * (1 - opt[k]["CD"] / float(polar(opt[k]["CL"]))))
    assert summary["samples"] == {"baseline": 15, "wandering": 40, "optimisation": 5}
    assert summary["eps"] == EPS_HAT
    assert summary["duration_s"] == pytest.approx(2.0 * 59 + 1.9)


def test_best_index_rates_readings_or_the_model():
    samples = [{"alpha": 1.0, "u_cmd": [0.0] * 5, "CL": 0.65, "CD": 0.050},  # the luckiest reading
               {"alpha": 2.0, "u_cmd": [1.0] * 5, "CL": 0.65, "CD": 0.060},
               {"alpha": 3.0, "u_cmd": [2.0] * 5, "CL": 0.80, "CD": 0.055}]  # low drag, far from CLt
    assert best_index(samples, 0.65) == 0

    def model(x):  # a model that believes the second point is the best
        return np.array([[0.65, 0.070], [0.65, 0.052], [0.80, 0.040]])[np.searchsorted([1.0, 2.0, 3.0], x[:, 0])]
    assert best_index(samples, 0.65, model) == 1


def test_table3_is_consistent_with_the_polar_and_the_model(report, template):
    _, summary = report
    points, model, domain = template[1]["points"], template[1]["model"], template[1]["domain"]
    polar = JigPolar.fit([p["CL"] for p in points], [p["CD"] for p in points])
    assert list(summary["table3"]) == ["0.35", "0.5", "0.65", "0.8"]
    for CLt in CLTS:
        r = summary["table3"][f"{CLt:g}"]
        assert r["reduction_pct"] == pytest.approx(100 * (1 - r["CD"] / float(polar(CLt))))
        assert r["CD_jig"] == pytest.approx(float(polar(CLt)))
        assert r["LD"] == pytest.approx(r["CL"] / r["CD"])
        x = np.r_[r["alpha"], r["u"]]
        assert model.predict(domain.normalise(x)) == pytest.approx([r["CL"], r["CD"]])
        assert r["feasible"] and np.max(np.abs(r["z"])) <= 10.0 + 1e-9
        assert r["paper"]["reduction_pct"] == PAPER_TABLE3[CLt][3]


def test_table2_is_a_replayed_model_on_its_held_out_fold(report, template):
    d, summary = report
    stream, final, domain = template[1]["stream"], template[1]["model"], template[1]["domain"]
    rep = replay(load_run(d))
    model = held_out_model(final, rep, domain)
    # the replay's model is of the final one's kind and learnt the training fold only
    replayed, buffer_, _ = replay_training((rep.x, rep.y), domain, final.sizes, 0, 0.25, trend=False, width=1.0)
    assert np.array_equal(buffer_.split(0.25)[1], rep.val)
    assert model.sizes == final.sizes and model.trend is None
    assert model.predict(domain.normalise(rep.x)) == pytest.approx(replayed.predict(domain.normalise(rep.x)))
    # the stream as the optimiser process sends it: the sweep (inside the domain) at the misalignment
    # phase, then every wandering and optimisation sample
    assert rep.x == pytest.approx(stream[:, :6]) and rep.y == pytest.approx(stream[:, 6:])
    buffer = ReplayBuffer(len(stream), seed=0)
    for r in stream:
        buffer.add(r[:6], r[6:])
    assert np.array_equal(rep.val, buffer.split(0.25)[1]) and np.array_equal(rep.train, buffer.split(0.25)[0])
    t2 = summary["table2"]
    assert t2["n_val"] + t2["n_train"] == len(stream) and abs(t2["n_val"] - 0.25 * len(stream)) <= 3
    y, p = stream[rep.val, 6:], model.predict(domain.normalise(stream[rep.val, :6]))
    for m, name in enumerate(("CL", "CD")):
        rmse = np.sqrt(np.mean((p[:, m] - y[:, m]) ** 2))
        assert t2[name]["rmse"] == pytest.approx(rmse)
        assert t2[name]["nrmse_pct"] == pytest.approx(100 * rmse / np.ptp(y[:, m]))
    ld = np.sqrt(np.mean((p[:, 0] / p[:, 1] - y[:, 0] / y[:, 1]) ** 2))
    assert t2["L/D"]["rmse"] == pytest.approx(ld)


def test_truth_section(report):
    _, summary = report
    t = summary["truth"]
    assert t["eps_error"] == pytest.approx(EPS_HAT - EPS_TRUE)
    row = t["optimum"]["0.65"]
    assert row["achieved_pct"] == summary["best"]["0.65"]["reduction_pct"]
    assert row["ratio"] == pytest.approx(row["achieved_pct"] / 6.25)
    assert row["predicted_pct"] == summary["table3"]["0.65"]["reduction_pct"]
    assert t["best_true"]["ratio"] == pytest.approx(5.0 / 6.25) and t["best_true"]["CLt"] == 0.65
    assert row["recommended_pct"] == 5.5 and row["recommended_ratio"] == pytest.approx(5.5 / 6.25)
    assert t["table3_CD_error_pct"] == {"0.65": 0.8, "0.8": None}
    md = (report[0] / "report.md").read_text()
    assert "| 0.65 | 0.06000 | +1.00 | 6.2 | 5.50 | 0.88 |" in md and "n/a at 0.8" in md


def test_the_recommendation_is_the_runs_answer(report, template):
    d, summary = report
    rec = json.loads((d / "recommendations.jsonl").read_text())
    r = summary["recommended"]["0.65"]
    assert summary["method"] == "rbf" and r["method"] == "rbf" and r["alpha"] == rec["alpha"]
    assert r["reduction_pct"] == pytest.approx(100 * (1 - rec["CD_hat"] / float(JigPolar.fit([p['CL'] for p in template[1]['points']], [p['CD'] for p in template[1]['points']])(0.65))))
    md = (d / "report.md").read_text()
    assert "## Recommended shape (the run's answer)" in md and f"| 0.65 | rbf | {rec['alpha']:+.2f} |" in md


def test_a_gp_run_is_reported_with_its_own_model(run_dir, template):
    """Table III and the best sample's rating come from the run's method: "gp", fitted to the stream."""
    info = json.loads((run_dir / "run.json").read_text())
    (run_dir / "run.json").write_text(json.dumps({**info, "method": "gp", "seed": 3}))
    run = load_run(run_dir)
    method = final_method(run)
    assert isinstance(method, GaussianProcess) and len(method.x) == len(replay(run).x) == len(template[1]["stream"])
    summary = write_report(run_dir, CLts=(0.5, 0.65))
    assert summary["method"] == "gp"
    for key in ("0.5", "0.65"):
        x = method.recommend(float(key))
        assert summary["table3"][key]["alpha"] == pytest.approx(x[0], abs=1e-6) and summary["table3"][key]["feasible"]
    opt = [s for s in template[1]["samples"] if s["phase"] == "optimisation"]
    assert summary["best"]["0.65"]["i"] == opt[best_index(opt, 0.65, method.predict)]["i"]
    # the rig's GP was fitted again at every sample, each fit from the last one's hyperparameters: the
    # report starts from those its recommendation was made on, and reports that recommendation's model
    rep, online = replay(run), GaussianProcess(run.domain, 3)
    for k, (x, y, t) in enumerate(zip(rep.x, rep.y, rep.t)):
        online.add(x, y, t)
        if k >= 20 and k % 5 == 0:
            online.predict(x[None])
    x = online.recommend(0.65)
    (run_dir / "recommendations.jsonl").write_text(json.dumps({
        "phase_no": 3, "method": "gp", "CLt": 0.65, "alpha": float(x[0]), "u": x[1:].tolist(),
        "z": run.domain.z(x).tolist(), "CL_hat": 0.65, "CD_hat": 0.06, "hyper": online.model.hyper}) + "\n")
    assert final_method(load_run(run_dir)).recommend(0.65) == pytest.approx(x, abs=1e-3)
    (run_dir / "recommendations.jsonl").write_text(json.dumps({
        "method": "gp", "CLt": 0.65, "alpha": 1.0, "u": [0.0] * 5, "z": [0.0] * 12, "CL_hat": 0.65, "CD_hat": 0.06,
        "hyper": [1.0]}) + "\n")
    with pytest.raises(ValueError, match=r"recommendations.jsonl line 1: 'hyper' must be"):
        load_run(run_dir)
    info["method"] = "simplex"
    (run_dir / "run.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"run.json: method 'simplex' is not one of gp, rbf, paper"):
        load_run(run_dir)


def test_missing_files_say_not_run(run_dir):
    for name in ("model.npz", "training.jsonl", "baseline.json", "misalignment.json"):
        (run_dir / name).unlink()
    lines = (run_dir / "samples.jsonl").read_text().splitlines()
    (run_dir / "samples.jsonl").write_text("\n".join(ln for ln in lines if '"optimisation"' not in ln) + "\n")
    summary = write_report(run_dir)
    assert summary["figures"] == [] and summary["best"] == {} and summary["eps"] is None
    assert summary["table2"] is None and summary["table3"] is None and summary["truth"] is None
    assert not any((run_dir / name).exists() for name in FIGURES)
    assert (run_dir / "report.md").read_text().count("not run") >= 5
    for name in ("samples.jsonl",):  # nothing measured at all
        (run_dir / name).unlink()
    assert write_report(run_dir)["samples"] == {"baseline": 0, "wandering": 0, "optimisation": 0}


def test_model_without_optimisation(run_dir):
    lines = (run_dir / "samples.jsonl").read_text().splitlines()
    (run_dir / "samples.jsonl").write_text("\n".join(ln for ln in lines if '"optimisation"' not in ln) + "\n")
    summary = write_report(run_dir, CLts=(0.5,))
    assert summary["best"] == {} and list(summary["table3"]) == ["0.5"]
    assert summary["figures"] == ["fig12_polar.png", "fig16_rmse.png", "fig17_predicted_shapes.png"]


@pytest.mark.parametrize("name, corrupt, message", [
    ("samples.jsonl", lambda t: t.replace('"CL": ', '"CL": "x", "_": ', 1), r"samples.jsonl line 1: 'CL' must be"),
    ("samples.jsonl", lambda t: t + "{not json\n", r"samples.jsonl line 61: not valid JSON"),
    ("baseline.json", lambda t: t[:-5], r"baseline.json: not valid JSON"),
    ("misalignment.json", lambda t: t.replace('"eps"', '"e"'), r"misalignment.json: missing key 'eps'"),
    ("training.jsonl", lambda t: t.replace('"rmse_val": [null, null]', '"rmse_val": [1]'),
     r"training.jsonl line 1: 'rmse_val' must be"),
    ("run.json", lambda t: t.replace('"q": 5', '"q": 0'), r"run.json: bad domain"),
    ("model.npz", None, r"model.npz: not a saved OnboardModel"),
    ("recommendations.jsonl", lambda t: t.replace('"CD_hat"', '"CDhat"'),
     r"recommendations.jsonl line 1: missing key 'CD_hat'"),
])
def test_malformed_files_name_the_file(run_dir, name, corrupt, message):
    path = run_dir / name
    if corrupt is None:
        path.write_bytes(b"garbage")
    else:
        path.write_text(corrupt(path.read_text()))
    with pytest.raises(ValueError, match=message):
        write_report(run_dir)


def test_cli(run_dir, capsys):
    assert report_main([str(run_dir), "--CLt", "0.5", "0.65", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert list(summary["table3"]) == ["0.5", "0.65"]
    assert report_main([str(run_dir / "nowhere")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_compare_truth_scores_the_recommendation_and_table3(run_dir, template):
    from tools.compare_truth import truth

    plant, domain = template[1]["plant"], template[1]["domain"]
    t = truth(run_dir, plant, EPS_TRUE)
    rec = json.loads((run_dir / "recommendations.jsonl").read_text())
    a = plant.evaluate(rec["alpha"] - EPS_HAT + EPS_TRUE, np.array(rec["z"]), V, RHO)  # the table at alpha − eps
    r = t["recommended_true"]["0.65"]
    assert (r["CL"], r["CD"]) == pytest.approx((a.CL, a.CD))
    jig = plant.trim(a.CL, np.zeros(len(plant.y_act)), V, RHO)
    assert r["reduction_pct"] == pytest.approx(100 * (1 - a.CD / jig.CD))
    assert set(t["table3_true"]) == {"0.35", "0.5", "0.65", "0.8"} and set(t["optimum"]) == {"0.65"}
    table3 = write_report(run_dir)["table3"]["0.5"]  # the same final model, the same Table III
    trimmed = plant.trim(0.5, np.array(table3["z"]), V, RHO, alpha0=table3["alpha"])
    ref = reference(plant, 0.5, domain.z_max, V, RHO)
    assert t["table3_true"]["0.5"]["CD_error_pct"] == pytest.approx(100 * (trimmed.CD / ref["CD_opt"] - 1), abs=1e-6)
