"""The online training replayed off-line and its predicted optima (paper §VI-D): core and tools/predict_offline."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dsim.spec import Var
from processes.optimiser.domain import Domain
from processes.optimiser.offline import Trainer, physical_predict, predict_optima, replay_training
from processes.optimiser.reduction import coefficients
from processes.optimiser.wander import wander
from processes.windtunnel.plant import Plant
from tools.bench_optimiser import plant_samples
from tools.predict_offline import main as predict_offline
from tools.predict_offline import ideal, read_recording, read_run, rezero, write_run

from .conftest import wait_for
from .test_rbf import polar
from .test_recording import Recorder, observer

DOMAIN = Domain()
SIZES = (40, 60)


def synthetic(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """n feasible wandering inputs and a smooth wing-like (CL, CD) of them."""
    x = wander(DOMAIN, n, seed)
    return x, polar(DOMAIN.normalise(x))


def test_replay_training_trains_once_per_sample_from_min_samples():
    x, y = synthetic(40)
    # the networks alone, whose training error falls iteration by iteration (a trend fits the first 10 exactly)
    model, buffer, history = replay_training((x, y), DOMAIN, SIZES, seed=3, min_samples=10, trend=False, width=1.0)
    assert len(buffer) == 40 and model.calls == len(history) == 40 - 10 + 1
    assert [h["samples"] for h in history] == list(range(10, 41))
    assert [h["iteration"] for h in history] == list(range(1, 32))
    assert all(h["train"] + h["validation"] == h["samples"] for h in history)
    assert history[-1]["validation"] == 10  # 25% of two blocks of 20 arrivals, exactly
    assert abs(history[9]["validation"] - 0.25 * history[9]["samples"]) <= 2
    train, val = buffer.split(0.25)
    assert np.allclose(history[-1]["rmse_val"], model.rmse(DOMAIN.normalise(buffer.x[val]), buffer.y[val]))
    assert np.allclose(history[-1]["rmse_train"], model.rmse(DOMAIN.normalise(buffer.x[train]), buffer.y[train]))
    first, last = np.array(history[0]["rmse_train"]), np.array(history[-1]["rmse_train"])
    assert np.all(last < first)


def test_the_per_sample_trainer_is_replay_training():
    x, y = synthetic(30)
    model, buffer, history = replay_training((x, y), DOMAIN, SIZES, seed=5, validation_fraction=0.25)
    trainer = Trainer(DOMAIN, SIZES, seed=5, validation_fraction=0.25)
    steps = [trainer.add(xi, yi) for xi, yi in zip(x, y)]
    assert steps[:9] == [None] * 9 and [s for s in steps if s is not None] == history
    assert np.array_equal(trainer.buffer.x, buffer.x)
    a, b = trainer.model.to_arrays(), model.to_arrays()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_the_online_trainer_learns_every_sample():
    """On the rig every sample costs tunnel time: the trainer's model learns all of them by default."""
    x, y = synthetic(30)
    trainer = Trainer(DOMAIN, SIZES, seed=5)
    steps = [s for s in (trainer.add(xi, yi) for xi, yi in zip(x, y)) if s is not None]
    assert all(s["train"] == s["samples"] and s["validation"] == 0 and s["rmse_val"] is None for s in steps)
    assert steps[-1]["samples"] == 30
    held_out = Trainer(DOMAIN, SIZES, seed=5, validation_fraction=0.25)
    last = [held_out.add(xi, yi) for xi, yi in zip(x, y)][-1]
    assert last["train"] < 30 and last["validation"] > 0


def test_trainer_refuses_a_fold_that_leaves_nothing_to_train():
    with pytest.raises(ValueError, match="validation_fraction"):
        Trainer(DOMAIN, SIZES, validation_fraction=1.0)


def test_predict_optima_are_feasible_points_of_the_model():
    x, y = synthetic(40)
    model, _, _ = replay_training((x, y), DOMAIN, SIZES, seed=3)
    optima = predict_optima(model, DOMAIN, [0.35, 0.65], seed=2)
    assert [o["CLt"] for o in optima] == [0.35, 0.65]
    for o in optima:
        xo = np.r_[o["alpha"], o["u"]]
        assert o["feasible"] and DOMAIN.feasible(xo) and np.max(np.abs(o["z"])) <= DOMAIN.z_max + 1e-9
        assert np.allclose(o["z"], DOMAIN.z(xo))
        assert np.allclose(physical_predict(model, DOMAIN)(xo[None])[0], [o["CL_hat"], o["CD_hat"]])
        assert abs(o["CL_hat"] - o["CLt"]) < 0.01 and o["J"] < 0  # eq. 3 peaks sharply at CLt


def test_a_run_directory_teaches_the_re_reduced_baseline_then_wandering_and_optimisation(tmp_path, capsys):
    jig = np.column_stack([[-12.0, -4.0, 0.0, 4.0], np.zeros((4, 5))])  # -12 deg: outside the domain
    xw, yw = synthetic(24)
    x = np.vstack([jig, xw])
    y = np.vstack([polar(DOMAIN.normalise(np.clip(jig, DOMAIN.lo, DOMAIN.hi))), yw])
    phases = ["baseline"] * 4 + ["wandering"] * 20 + ["optimisation"] * 4
    write_run(tmp_path, x, y, phases, DOMAIN, eps=1.6)
    lines = [json.loads(line) for line in (tmp_path / "samples.jsonl").read_text().splitlines()]
    assert lines[1]["alpha"] == pytest.approx(-5.6) and lines[1]["eps"] == 0.0  # as reduced before eps

    src = read_run(tmp_path)
    assert src.counts == {"baseline": 3, "wandering": 20, "optimisation": 4, "not taught": 4}
    assert np.allclose(src.x, x[1:]) and np.allclose(src.y, y[1:])  # baseline.json's, inside the domain
    assert src.domain == DOMAIN and (src.V, src.rho) == (15.0, 1.225)

    assert predict_offline([str(tmp_path), "--CLt", "0.5", "--sizes", *map(str, SIZES), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] == 27 and len(out["history"]) == 27 - 10 + 1 and out["truth"] is None
    assert len(out["optima"]) == 1 and out["optima"][0]["feasible"] and "truth" not in out["optima"][0]


def test_a_run_directorys_readings_are_reduced_again_with_the_drift_through_all_of_its_zeros(tmp_path):
    """Online the optimiser knew only the zeros before a sample; read_run fits the drift to all of them."""
    drift = np.array([1e-3, 2e-3, 0.0])  # N/s, linear: the line through the zeros is exact
    zeros = [{"zero": k + 1, "t": t, "F": (drift * t).tolist()} for k, t in enumerate((0.0, 100.0, 200.0))]
    eps, q, area = 1.5, 137.0, 0.54
    rng = np.random.default_rng(3)
    records, truth = [], []
    for i, (phase, psi, t) in enumerate([("baseline", -4.0, 10.0), ("baseline", 2.0, 20.0), ("wandering", 1.0, 90.0),
                                         ("wandering", 3.0, 150.0), ("optimisation", 2.5, 190.0)]):
        alpha = psi + eps
        F_true = np.array([rng.uniform(-3, 3), rng.uniform(10, 50), 0.1])
        truth.append(coefficients(F_true[0], F_true[1], alpha, q, area))
        F_zero = np.zeros(3)  # what the optimiser subtracted: nothing, so the drift is in its CL, CD
        F = F_true + drift * t - F_zero
        CL, CD = coefficients(F[0], F[1], psi if phase == "baseline" else alpha, q, area)
        records.append({"i": i, "phase": phase, "psi": psi, "alpha": psi if phase == "baseline" else alpha,
                        "u_cmd": [0.0] * 5, "CL": float(CL), "CD": float(CD), "F": F.tolist(), "F_zero": F_zero.tolist(),
                        "t_average": t, "q": q, "V": 15.0, "rho": 1.225})
    (tmp_path / "samples.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (tmp_path / "zeros.jsonl").write_text("".join(json.dumps(z) + "\n" for z in zeros))
    online = [{"psi": r["psi"], "alpha": r["psi"] + eps, "CL": 0.0, "CD": 0.0} for r in records[:2]]
    (tmp_path / "baseline.json").write_text(json.dumps({"eps": eps, "points": online}))
    (tmp_path / "run.json").write_text(json.dumps({"domain": {"alpha": [-6.0, 8.0], "u": [-10.0, 10.0], "q": 5,
                                                              "z_max": 10.0}, "area_m2": area}))
    src = read_run(tmp_path)
    assert src.counts["re-zeroed"] == 5
    np.testing.assert_allclose(src.y, np.array(truth), atol=1e-12)
    np.testing.assert_allclose(src.x[:, 0], [r["psi"] + eps for r in records])
    as_recorded = read_run(tmp_path, zeros="online")
    assert "re-zeroed" not in as_recorded.counts
    np.testing.assert_allclose(as_recorded.y, [[0.0, 0.0]] * 2 + [[r["CL"], r["CD"]] for r in records[2:]])
    with pytest.raises(ValueError, match="zeros must be 'all' or 'online', got 'some'"):
        read_run(tmp_path, zeros="some")


def test_a_run_taken_up_by_a_new_launch_is_re_zeroed_with_a_drift_for_each_launch(tmp_path):
    """`dsim up --resume`: the second launch's balance started afresh, its zero jumped; each launch's samples
    get the line through that launch's zeros."""
    drift, q, area = np.array([1e-3, 2e-3, 0.0]), 137.0, 0.54
    zero = {"A": lambda t: drift * t, "B": lambda t: np.array([-0.5, 0.3, 0.0]) + drift * (t - 120.0)}
    zeros = [{"zero": k + 1, "t": t, "F": zero[launch](t).tolist(), "before_sample": before, "launch": launch}
             for k, (t, before, launch) in enumerate([(0.0, 0, "A"), (50.0, 1, "A"), (100.0, 2, "A"),
                                                      (120.0, 3, "B"), (150.0, 3, "B"), (200.0, 4, "B")])]
    records, truth = [], []
    for i, (t, launch) in enumerate([(10.0, "A"), (60.0, "A"), (110.0, "A"), (140.0, "B"), (210.0, "B")]):
        F_true = np.array([1.0 + i, 20.0 + 5 * i, 0.1])
        truth.append(coefficients(F_true[0], F_true[1], 2.0, q, area))
        F = F_true + zero[launch](t)
        records.append({"i": i, "phase": "wandering", "psi": 0.5, "alpha": 2.0, "u_cmd": [0.0] * 5, "CL": 0.0,
                        "CD": 0.0, "F": F.tolist(), "F_zero": [0.0] * 3, "t_average": t, "q": q})
    got = rezero(records, zeros, 1.5, area)
    np.testing.assert_allclose([[r["CL"], r["CD"]] for r in got], np.array(truth), atol=1e-12)
    one = rezero(records, [z | {"launch": None} for z in zeros], 1.5, area)  # as one drift: the jump is in it
    assert not np.allclose([[r["CL"], r["CD"]] for r in one], np.array(truth), atol=1e-3)


def test_plant_data_is_compared_with_the_true_optimum(tmp_path, capsys):
    x, y, phases = plant_samples(DOMAIN, seed=0)
    write_run(tmp_path, x[::4], y[::4], phases[::4], DOMAIN)
    assert predict_offline([str(tmp_path), "--CLt", "0.65", "--preset", "physical", "--sizes", *map(str, SIZES),
                            "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["truth"]["preset"] == "physical"
    assert (out["truth"]["V"], out["truth"]["rho"]) == pytest.approx((15.0, 1.225))  # the samples' mean
    t = out["optima"][0]["truth"]
    assert t["CD_opt"] < t["CD_jig"] and t["CD"] >= t["CD_opt"] * (1 - 1e-3)  # nothing beats the optimum
    assert t["CD_error_pct"] == pytest.approx(100 * (t["CD"] / t["CD_opt"] - 1))
    assert DOMAIN.alpha[0] - 2 < t["alpha"] < DOMAIN.alpha[1] and np.isfinite(t["CL_commanded"])


def test_ideal_swaps_the_readings_for_the_rigs_truth_at_the_true_angle(tmp_path, capsys):
    x, y_true, phases = plant_samples(DOMAIN, seed=0)  # hosts.yaml's rig: the physical plant, eps_true 1.6
    x, y_true, phases = x[::4], y_true[::4], phases[::4]
    noisy = y_true + np.random.default_rng(1).normal(0.0, [0.01, 0.002], y_true.shape)
    write_run(tmp_path, x, noisy, phases, DOMAIN, eps=1.5)  # the run's estimate: 0.1 deg off
    src = read_run(tmp_path)
    assert np.allclose(src.psi, src.x[:, 0] - 1.5)
    truth = ideal(src, "hosts.yaml", src.V, src.rho)
    # the plant at psi + 1.6 with each commanded shape: the readings are gone, the inputs stay as recorded
    want = [(lambda a: [a.CL, a.CD])(Plant(preset="physical").evaluate(psi + 1.6, DOMAIN.z(xi), 15.0, 1.225))
            for xi, psi in zip(src.x, src.psi)]
    assert np.array_equal(truth.x, src.x) and np.allclose(truth.y, want, rtol=1e-9, atol=1e-10)  # the solver warm-starts
    assert not np.allclose(truth.y, src.y, atol=1e-3)
    assert predict_offline([str(tmp_path), "--ideal", "hosts.yaml", "--CLt", "0.65", "--sizes", *map(str, SIZES),
                            "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ideal"] == "hosts.yaml"
    assert predict_offline([str(tmp_path), "--ideal", "hosts.lab.yaml", "--CLt", "0.65"]) == 2  # a real rig
    assert "not a simulated rig" in capsys.readouterr().err


def test_a_recording_gives_its_opt_sample_stream(make_bus, tmp_path, capsys):
    x, y = synthetic(24)
    samples = np.column_stack([np.arange(len(x)), x, y])  # [i, alpha, u, CL, CD], as the optimiser sends them
    opt = make_bus("opt", outputs=[Var("opt.sample", shape=(9,), kind="stream")])
    opt.write("opt.sample", samples[0])
    opt.end_step()
    obs = observer(make_bus, ("opt.*",), ["opt.sample"])
    rec = Recorder(obs, tmp_path / "run.mcap")
    for s in [*samples[1:], samples[-1]]:  # the last one twice: a resumed run sends its samples again
        opt.write("opt.sample", s)
        opt.end_step()
    wait_for(lambda: np.array_equal(obs.read("opt.sample").value, samples[-1]), 5, what="the last sample")
    rec.result()

    src = read_recording(tmp_path / "run.mcap")
    n = len(src.x)
    assert n in (24, 23)  # the sample from before the recording may be in it
    assert np.array_equal(np.column_stack([src.x, src.y]), samples[-n:, 1:])
    assert src.domain == DOMAIN and src.V is None and src.counts == {"opt.sample": n}
    assert predict_offline([str(tmp_path / "run.mcap"), "--CLt", "0.5", "--sizes", *map(str, SIZES), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["optima"][0]["feasible"]
