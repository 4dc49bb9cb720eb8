"""How the optimisation phase picks its samples and what it recommends: one small class per method.

A method learns each measured sample (`add`: physical x, [CL, CD], the time of its average) and answers
`propose(CLt, k)`, the next optimisation sample, `recommend(CLt)`, the shape it hands over, and
`predict(X)`, its model's [CL, CD] at physical points (n, dim) (what rates the measured samples). Pure
numpy: the optimiser process runs them on the rig, tools/bench_loop.py off-line on the plant.

- "paper": Algorithm 1 as printed: the two RBF networks alone, CMA-ES on their mean (§III).
- "rbf": the networks on a polynomial trend (rbf.py), CMA-ES on their mean.
- "gp" (the default): a GP of CL and CD that models the balance's slow wander in time (gp.py); each
  sample minimises the lower confidence bound CD − kappa·σ_CD at the predicted CLt within the TE
  limit (Bayesian optimisation's LCB with the constraint handled exactly by the search), so the model's
  uncertainty draws samples where the drag could be lower; the recommendation is the optimum of the
  final model's mean. Figures against the others: docs/results.md (tools/bench_loop.py).
The RBF methods take their model from `model` (the trainer's on the rig, a local `Trainer` off-line).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from .domain import Domain
from .gp import LiftDragGP
from .offline import PAPER_MODEL, WIDTH, Trainer, physical_predict
from .search import search

METHODS = ("gp", "rbf", "paper")
DEFAULT = "gp"
KAPPA = 1.0  # the LCB's weight on the CD std (method "gp")


class Method(Protocol):
    name: str
    uses_trainer: bool  # proposes on the trainer's newest model (the rig waits for it before each proposal)

    def add(self, x: np.ndarray, y: np.ndarray, t: float) -> None: ...

    def propose(self, CLt: float, k: int) -> np.ndarray: ...

    def recommend(self, CLt: float) -> np.ndarray: ...

    def predict(self, X: np.ndarray) -> np.ndarray: ...

    def record(self) -> dict: ...  # what a recommendation's record keeps to rebuild this model (report.final_method)


class Networks:
    """The RBF methods ("paper", "rbf"): CMA-ES on the mean of the newest onboard model.

    model: where the newest model comes from (the trainer's, on the rig); None trains one here."""

    def __init__(self, domain: Domain, name: str = "rbf", seed: int = 0,
                 model: Callable[[], object] | None = None) -> None:
        if name not in ("rbf", "paper"):
            raise ValueError(f"Networks method {name!r} must be 'rbf' or 'paper'")
        self.name, self.domain, self.seed = name, domain, seed
        self.uses_trainer = model is not None
        self.trainer = None if model is not None else Trainer(
            domain, seed=seed, **(PAPER_MODEL if name == "paper" else {"width": WIDTH}))
        self._model = model if model is not None else (lambda: self.trainer.model)

    def add(self, x: np.ndarray, y: np.ndarray, t: float) -> None:
        if self.trainer is not None:
            self.trainer.add(x, y)

    def propose(self, CLt: float, k: int) -> np.ndarray:
        return search(self.predict, CLt, self.domain, seed=self.seed * 1000 + k).x

    def recommend(self, CLt: float) -> np.ndarray:
        return search(self.predict, CLt, self.domain, seed=_recommend_rng(self.seed)).x

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n, 2) [CL, CD] the newest model predicts at physical X (n, dim)."""
        return physical_predict(self._model(), self.domain)(X)

    def record(self) -> dict:
        return {}  # the trainer's model.npz is the record


class GaussianProcess:
    """Method "gp": LCB samples on the GP of gp.py, the final mean's optimum recommended."""

    name = "gp"
    uses_trainer = False

    def __init__(self, domain: Domain, seed: int = 0, kappa: float = KAPPA, hyper: dict | None = None) -> None:
        """hyper: LiftDragGP.hyper of an earlier fit to the same samples, the first fit's start (the report
        refits the run's final model from the one its recommendation was made on)."""
        if not kappa >= 0:
            raise ValueError(f"kappa = {kappa} must be >= 0")
        self.domain, self.seed, self.kappa, self._hyper = domain, seed, kappa, hyper
        self.model = LiftDragGP(domain)
        self.x: list[np.ndarray] = []
        self.y: list[np.ndarray] = []
        self.t: list[float] = []
        self._fitted = 0

    def add(self, x: np.ndarray, y: np.ndarray, t: float) -> None:
        x, y = np.asarray(x, float), np.asarray(y, float)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.isfinite(t)):
            raise ValueError(f"a sample must be finite: x {x.tolist()}, y {y.tolist()}, t {t}")
        self.x.append(x)
        self.y.append(y)
        self.t.append(float(t))

    def _fit(self) -> None:
        if self._fitted != len(self.x):
            self.model.fit(np.array(self.x), np.array(self.y), np.array(self.t), self._hyper)
            self._fitted, self._hyper = len(self.x), None

    def propose(self, CLt: float, k: int) -> np.ndarray:
        self._fit()
        return search(self.model.lower_bound(self.kappa), CLt, self.domain, seed=self.seed * 1000 + k).x

    def recommend(self, CLt: float) -> np.ndarray:
        self._fit()
        return search(self.model.lower_bound(0.0), CLt, self.domain, seed=_recommend_rng(self.seed)).x

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n, 2) [CL, CD] the GP's mean at physical X (n, dim)."""
        self._fit()
        return self.model.predict(X)[0]

    def record(self) -> dict:
        """The fitted hyperparameters: the report's refit starts from them (`hyper`)."""
        self._fit()
        return {"hyper": self.model.hyper}


def _recommend_rng(seed: int) -> np.random.Generator:
    """The recommendation's search draws apart from every proposal's (seed * 1000 + k)."""
    return np.random.default_rng((seed, 1 << 20))


def make(name: str, domain: Domain, seed: int = 0, model: Callable[[], object] | None = None) -> Method:
    """The method called `name` (METHODS); model: the newest onboard model, for the RBF methods (`Networks`;
    None: they train their own)."""
    if name == "gp":
        return GaussianProcess(domain, seed)
    if name in ("rbf", "paper"):
        return Networks(domain, name, seed, model)
    raise ValueError(f"unknown method {name!r}: choose one of {', '.join(METHODS)}")
