"""The optimisation methods (methods.py), the GP that knows the balance's wander (gp.py), and bench_loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from processes.optimiser import PROCESS as Optimiser
from processes.optimiser.domain import Domain
from processes.optimiser.gp import LiftDragGP
from processes.optimiser.methods import DEFAULT, METHODS, GaussianProcess, make
from processes.optimiser.wander import wander

from .test_rbf import polar

DT, TAU = 3.0, 8.0  # s between samples, and the wander's correlation time (the quick matrix, the balance)


def ou(n: int, std: float, rng: np.random.Generator) -> np.ndarray:
    """n samples DT apart of an Ornstein–Uhlenbeck process of std `std` and correlation time TAU."""
    a = np.exp(-DT / TAU)
    g = np.empty(n)
    g[0] = std * rng.standard_normal()
    for k in range(1, n):
        g[k] = a * g[k - 1] + std * np.sqrt(1 - a * a) * rng.standard_normal()
    return g


def test_the_gp_sees_through_the_balance_wander():
    """Samples DT apart share a slow wander: the GP that models it in time errs less than the scatter, and
    less than the same GP told the scatter is white (tau ~0), on every one of four seeds."""
    domain = Domain()
    for seed in range(4):
        rng = np.random.default_rng(seed)
        x = wander(domain, 90, seed)
        truth = polar(domain.normalise(x))
        noise = np.column_stack([ou(90, 0.007, rng), ou(90, 0.0014, rng)])
        t = DT * np.arange(90)
        errors = []
        for tau in (TAU, 1e-3):
            gp = LiftDragGP(domain, tau_s=tau)
            gp.fit(x, truth + noise, t)
            errors.append(np.sqrt(np.mean((gp.predict(x)[0] - truth) ** 2, axis=0)))
        aware, white = errors
        assert np.all(aware < 0.6 * noise.std(axis=0)), (seed, aware, noise.std(axis=0))
        assert np.all(aware < white), (seed, aware, white)


def lift_like(x: np.ndarray) -> np.ndarray:
    """A known 2-D wing: CL linear in (alpha, u); at a given CL the drag is lowest at u = 3."""
    cl = 0.08 * (x[:, 0] + 5.0) + 0.01 * x[:, 1]
    return np.column_stack([cl, 0.02 + 0.05 * cl**2 + 2e-4 * (x[:, 1] - 3.0) ** 2])


def test_the_gp_method_finds_a_known_constrained_optimum_in_eighteen_samples():
    """6 space-filling samples, then 12 of the method's own, all noisy (white and slow): the recommended
    point has u within 0.5 mm of the optimum's 3 and its true CL within 0.005 of CLt, on each of three seeds."""
    domain = Domain(q=1)
    CLt = 0.6
    for seed in range(3):
        rng = np.random.default_rng(seed)
        method = GaussianProcess(domain, seed)
        slow = np.column_stack([ou(18, 0.003, rng), ou(18, 0.0004, rng)])
        for k, x in enumerate(wander(domain, 6, seed)):
            method.add(x, lift_like(x[None])[0] + slow[k] + rng.normal(0, [0.002, 0.0002]), DT * k)
        for k in range(6, 18):
            x = method.propose(CLt, k)
            assert domain.feasible(x)
            method.add(x, lift_like(x[None])[0] + slow[k] + rng.normal(0, [0.002, 0.0002]), DT * k)
        best = method.recommend(CLt)
        assert abs(best[1] - 3.0) < 0.5, (seed, best)
        assert abs(lift_like(best[None])[0, 0] - CLt) < 0.005, (seed, best)


def test_the_method_is_chosen_by_name():
    assert DEFAULT == "gp" and Optimiser.params["method"] == DEFAULT
    assert set(METHODS) == {"gp", "rbf", "paper"}
    assert make("gp", Domain()).name == "gp" and make("paper", Domain()).name == "paper"
    with pytest.raises(ValueError, match="unknown method 'cmaes': choose one of gp, rbf, paper"):
        make("cmaes", Domain())
    with pytest.raises(ValueError, match="method = 'bo' is not one of gp, rbf, paper"):
        Optimiser.check_params({**Optimiser.params, "method": "bo"})
    with pytest.raises(ValueError, match="a sample must be finite"):
        make("gp", Domain()).add(np.zeros(6), np.array([np.nan, 0.05]), 0.0)


def test_bench_loop_runs_every_method_on_the_same_protocol(tmp_path, capsys):
    """A tiny matrix through bench_loop: every method, the peer included, reports a recommended shape."""
    pytest.importorskip("sklearn")
    from tools.bench_loop import main

    matrix = tmp_path / "tiny.yaml"
    matrix.write_text(json.dumps({"name": "tiny", "settle_s": 0.2, "average_s": 0.5, "phases": [
        {"baseline": {"psi": [-4, 0, 4, 8]}}, {"wandering": {"samples": 16, "seed": 1}},
        {"optimisation": {"CLt": 0.65, "samples": 2}}]}))
    assert main(["--json", "--matrix", str(matrix), "--seeds", "1", "--workers", "1",
                 "--methods", "gp", "rbf", "gpbo"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["summary"]) == {"gp", "rbf", "gpbo"} and out["matrix"] == "tiny"
    for name in ("gp", "rbf", "gpbo"):
        rec = out["per_seed"][name]["1"]["recommended"]
        assert np.isfinite(rec["of_optimum_pct"]) and -6.0 <= rec["alpha"] <= 8.0
    assert main(["--markdown", "--matrix", str(matrix), "--seeds", "1", "2", "--workers", "1", "--methods", "rbf"]) == 0
    md = capsys.readouterr().out
    assert md.startswith(f"`python tools/bench_loop.py --matrix {matrix} --seeds $(seq 1 2) --workers 1 --methods rbf --markdown`")
    assert "Matrix tiny, preset physical, seeds 1–2, the balance's noise in time" in md
    (row,) = [ln for ln in md.splitlines() if ln.startswith("| rbf |")]
    assert len(row.split("|")) == 9
