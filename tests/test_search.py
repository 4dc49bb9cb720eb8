"""The optimiser's inner loop: the virtual-shape inverse, the cost (eq. 3), the repair, CMA-ES, the driver."""

from __future__ import annotations

import numpy as np
import pytest
from cmaes import CMA

from processes.optimiser.cost import CD_MIN, PENALTY, J, penalised
from processes.optimiser.domain import Domain
from processes.optimiser.search import CMAES, repair, search
from processes.wing.geometry import actuator_y
from processes.wing.shape import u_of_z, z_of_u

DOMAIN = Domain()
N = 6
A_CL = np.array([1.0, 0.3, -0.2, 0.1, 0.05])
U_STAR = np.array([14.0, 4.0, -3.0, 2.0, 1.0])  # the drag bucket: z(tip) = 18 mm, beyond the TE limit


def standin(X: np.ndarray) -> np.ndarray:
    """A smooth, rippled onboard model whose best shape at any CLt lies on the TE limit (several stations)."""
    u = X[:, 1:]
    CL = 0.08 * (X[:, 0] + 6.2) + 0.01 * u @ A_CL
    CD = (0.02 + 0.1 * CL**2 + 1e-4 * np.sum((u - U_STAR) ** 2, axis=1)
          + 1e-4 * np.sin(0.8 * u[:, 0]) * np.cos(0.6 * u[:, 1]))
    return np.column_stack([CL, CD])


def sphere(X: np.ndarray) -> np.ndarray:
    return np.sum(X**2, axis=-1)


def ellipsoid(X: np.ndarray) -> np.ndarray:
    return np.sum(10.0 ** (6 * np.arange(N) / (N - 1)) * X**2, axis=-1)


def rosenbrock(X: np.ndarray) -> np.ndarray:
    return np.sum(100 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1 - X[:, :-1]) ** 2, axis=-1)


# (function, x0, optimum, generations to f < 1e-8 at lambda = 150; measured 25–30, 41–47, 65–73 in 30 seeds)
BENCHMARKS = [(sphere, 0.5, 0.0, 40), (ellipsoid, 0.5, 0.0, 60), (rosenbrock, 0.0, 1.0, 100)]


# ---------------------------------------------------------------- virtual shape (eq. 2)

def test_u_of_z_inverts_z_of_u_single_and_batch():
    u = np.random.default_rng(0).normal(0, 3, (7, 5))
    assert np.allclose(u_of_z(z_of_u(u)), u, atol=1e-12)
    assert np.allclose(u_of_z(z_of_u(u[0])), u[0], atol=1e-12)
    y = np.linspace(0.1, 1.7, 20)
    assert np.allclose(u_of_z(z_of_u(u[:, :3], y), y, q=3), u[:, :3], atol=1e-12)


def test_u_of_z_is_the_least_squares_fit():
    z = np.sin(3 * actuator_y())  # not a quartic: the fit leaves a residual orthogonal to the basis
    u = u_of_z(z)
    assert np.allclose(z_of_u(np.eye(5)) @ (z - z_of_u(u)), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="stations"):
        u_of_z(np.zeros(11))
    with pytest.raises(ValueError, match="identifiable"):
        u_of_z(np.zeros(12), q=13)


# ---------------------------------------------------------------- cost (eq. 3)

def test_J_at_the_target_and_its_symmetry():
    assert J(0.5, 0.05, 0.5) == pytest.approx(-(0.5 / 0.05) * 2e-5 / 1e-4)  # −2
    d = np.linspace(0.0, 0.3, 7)
    assert np.allclose(J(0.5, 0.05, 0.5 + d), J(0.5, 0.05, 0.5 - d))  # the lift term is even in CL − CLt
    assert J(0.5, 0.05, 0.5 + 0.01) == pytest.approx(J(0.5, 0.05, 0.5) / 2)  # half at (CL − CLt)² = k1
    CL = np.linspace(0.2, 0.8, 61)
    assert np.argmin(J(CL, 0.05, 0.5)) == 30  # the minimum over CL at fixed drag is at CLt


def test_penalties_are_worse_than_every_valid_cost():
    CL, CD = np.meshgrid(np.linspace(-3, 3, 301), np.geomspace(CD_MIN, 2.0, 301))
    valid = J(CL, CD, 0.5)
    assert valid.max() < PENALTY and valid.min() > -PENALTY
    bad = J(np.array([0.5, 0.5, 0.5, 0.5, np.nan]), np.array([0.0, -0.01, -1e9, np.nan, 0.05]), 0.5)
    assert np.all(bad >= PENALTY) and bad[1] > bad[0]  # graded toward physical drag
    z = np.zeros((4, 12))
    z[:, 11] = [5.0, 10.0, 10.5, 12.0]
    cost = np.full(4, -2.0)
    out = penalised(cost, z, 10.0)
    assert np.array_equal(out[:2], cost[:2])  # on or inside the limit: untouched
    assert out[2] == 10.5**2 + PENALTY and out[3] > out[2] > bad.max()  # graded toward the limit


# ---------------------------------------------------------------- repair

def test_repair_makes_points_feasible_and_leaves_feasible_points_unchanged():
    X = DOMAIN.physical(np.random.default_rng(1).uniform(-1.5, 1.5, (2000, N)))
    R = repair(X, DOMAIN)
    assert R.shape == X.shape and np.all(DOMAIN.feasible(R))
    inside = DOMAIN.feasible(X)
    assert 0 < inside.sum() < len(X)
    assert np.array_equal(R[inside], X[inside])
    te_violations = ~inside & np.all((X >= DOMAIN.lo) & (X <= DOMAIN.hi), axis=1)
    assert np.allclose(np.abs(DOMAIN.z(R[te_violations])).max(axis=1), DOMAIN.z_max)  # onto the limit
    assert np.array_equal(repair(R, DOMAIN), R)
    box = repair(X, DOMAIN, te=False)
    assert np.array_equal(box, np.clip(X, DOMAIN.lo, DOMAIN.hi))


# ---------------------------------------------------------------- CMA-ES

def _generations(ask, tell, f, budget: int) -> int:
    """Generations to f < 1e-8 (budget + 1 if never)."""
    for g in range(1, budget + 1):
        X = ask()
        v = f(X)
        tell(X, v)
        if v.min() < 1e-8:
            return g
    return budget + 1


def _library_generations(f, x0: float, seed: int, budget: int) -> int:
    ref = CMA(mean=np.full(N, x0), sigma=0.5, population_size=150, seed=seed)
    return _generations(lambda: np.array([ref.ask() for _ in range(150)]),
                        lambda X, v: ref.tell(list(zip(X, v, strict=True))), f, budget)


@pytest.mark.parametrize(("f", "x0", "xopt", "budget"), BENCHMARKS, ids=["sphere", "ellipsoid", "rosenbrock"])
def test_cmaes_converges_within_budget_and_matches_the_library(f, x0, xopt, budget):
    own, lib = [], []
    for seed in range(6):
        es = CMAES(np.full(N, x0), 0.5, 150, seed=seed)
        own.append(_generations(es.ask, es.tell, f, budget))
        assert np.allclose(es.mean, xopt, atol=1e-3)  # the same optimum
        lib.append(_library_generations(f, x0, seed, budget))
    assert max(own) <= budget and max(lib) <= budget
    assert np.median(own) == pytest.approx(np.median(lib), rel=0.25)


def test_cmaes_is_seeded_and_checks_its_arguments():
    a, b = CMAES(np.zeros(3), 0.3, 10, seed=5), CMAES(np.zeros(3), 0.3, 10, seed=np.random.default_rng(5))
    assert np.array_equal(a.ask(), b.ask())
    for bad in ({"popsize": 1}, {"popsize": 2.5}, {"sigma": 0.0}, {"sigma": np.inf}, {"mean": np.zeros((2, 2))}):
        with pytest.raises(ValueError):
            CMAES(**{"mean": np.zeros(3), "sigma": 0.3, "popsize": 10, **bad})
    with pytest.raises(ValueError, match="tell needs"):
        a.tell(np.zeros((9, 3)), np.zeros(9))
    with pytest.raises(ValueError, match="NaN"):
        a.tell(np.zeros((10, 3)), np.full(10, np.nan))


def test_cmaes_clips_long_external_steps():
    es = CMAES(np.zeros(2), 1.0, 6, seed=0)
    X = es.ask()
    X[0] = [1e6, 0.0]  # an absurd injected point that scores best
    es.tell(X, np.r_[-1.0, np.zeros(5)])
    assert np.linalg.norm(es.mean) < 10  # the step was clipped to ~sqrt(n) + 2n/(n + 2), not 1e6


# ---------------------------------------------------------------- the driver on the stand-in

@pytest.fixture(scope="module")
def runs():
    return {c: [search(standin, 0.5, constraint=c, polish=c == "exact", seed=s) for s in range(4)]
            for c in ("exact", "penalty")}


def test_exact_handling_ends_feasible_on_the_limit_and_as_good_as_the_penalty(runs):
    for r in runs["exact"]:
        assert r.feasible and r.stop == "tol" and r.generations < 150
        assert np.abs(DOMAIN.z(r.x)).max() == pytest.approx(DOMAIN.z_max, abs=1e-9)
        assert r.CL == pytest.approx(0.5, abs=2e-3)
        assert r.J == pytest.approx(J(r.CL, r.CD, 0.5)) and np.allclose(standin(r.x[None])[0], [r.CL, r.CD])
        assert r.evaluations > 150 * r.generations  # the polish's evaluations are counted too
    best_penalty = min(r.J for r in runs["penalty"])
    assert all(r.J <= best_penalty + 1e-9 for r in runs["exact"])
    assert max(r.J for r in runs["exact"]) - min(r.J for r in runs["exact"]) < 1e-9  # the same optimum


def test_the_penalty_stalls_the_1e6_rule_on_the_limit(runs):
    # DESIGN §6: some candidates always straddle the limit and score ~PENALTY, so max − min never drops
    # below 1e-6; the search ends when the distribution collapses instead.
    for r in runs["penalty"]:
        assert r.feasible and r.stop == "condition" and not r.polished
        assert r.generations > max(e.generations for e in runs["exact"])


def test_the_polish_improves_on_cma_es_alone():
    plain = search(standin, 0.5, polish=False, seed=0)
    polished = search(standin, 0.5, seed=0)
    assert polished.polished and polished.J < plain.J and polished.generations == plain.generations
    assert not plain.polished and plain.feasible


def test_search_is_reproducible_and_reports_its_stop():
    a, b = search(standin, 0.65, seed=3), search(standin, 0.65, seed=np.random.default_rng(3))
    assert np.array_equal(a.x, b.x) and a.generations == b.generations and a.evaluations == b.evaluations
    capped = search(standin, 0.65, max_generations=5, polish=False, seed=3)
    assert capped.stop == "generations" and capped.generations == 5 and capped.evaluations == 750
    assert search(standin, 0.65, tolx=0.05, polish=False, seed=3).stop == "step"
    assert a.alpha == a.x[0] and np.array_equal(a.u, a.x[1:])


def test_a_model_predicting_no_drag_does_not_win():
    def broken(X: np.ndarray) -> np.ndarray:
        Y = standin(X)
        Y[X[:, 0] > 8.0, 1] = 1e-9  # nonsense: "infinitely efficient" at high alpha …
        Y[X[:, 0] < -5.0, 1] = -0.01  # … and negative drag at low alpha
        return Y

    r = search(broken, 0.5, seed=0)
    assert r.feasible and r.CD > CD_MIN and -5.0 <= r.x[0] <= 8.0
    CL = broken(np.array([[9.0, 0, 0, 0, 0, 0]]))[0, 0]
    assert -(CL / 1e-9) * 2e-5 / (1e-4 + (CL - 0.5) ** 2) < r.J  # what eq. 3 unguarded would have preferred


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"CLt": np.nan}, ValueError), ({"CLt": "0.5"}, ValueError), ({"popsize": 1}, ValueError),
    ({"sigma0": -1.0}, ValueError), ({"max_generations": 0}, ValueError), ({"tol": -1.0}, ValueError),
    ({"constraint": "soft"}, ValueError), ({"predict": lambda X: X[:, :1]}, ValueError),
    ({"predict": None}, TypeError),
])
def test_search_rejects_bad_arguments(kwargs, error):
    with pytest.raises(error):
        search(**{"predict": standin, "CLt": 0.5, **kwargs})


def test_polish_starts_must_be_a_count():
    with pytest.raises(ValueError, match="polish_starts"):
        search(lambda X: np.zeros((len(X), 2)) + [0.5, 0.05], 0.5, polish_starts=-1)
