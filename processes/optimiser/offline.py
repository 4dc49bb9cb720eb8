"""The online training simulated off-line, and the optima the trained model predicts (paper §VI-D).

Measured samples are fed to the onboard model one at a time, as the experiment's trainer does: each
enters the replay buffer, and from `min_samples` on the model is trained for one iteration (25 epochs,
mini-batch 32) on the buffer's training fold. On the rig every sample costs tunnel time, so the trainer
learns all of them (validation_fraction 0); the paper's offline replay (§VI-D) holds a fixed 25 % out
(`replay_training`, buffer.py) for the validation RMSE of Table II. `Trainer` is that per-sample step, for the
trainer process as much as for `replay_training`; `predict_optima` then runs the optimiser's search
on the trained model for each target CL. Pure numpy: no bus.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from processes.trainer.buffer import ReplayBuffer
from processes.trainer.rbf import OnboardModel

from .domain import Domain
from .search import Predict, search

MIN_SAMPLES = 10  # the first training waits for this many samples
WIDTH = 4.0  # the networks' initial radii, in neuron spacings (rbf.py: trend)
CAPACITY = 1000  # replay buffer size: more than an experiment measures (the paper never filled it)
HOLD_OUT = 0.25  # the offline replay's validation fold (paper §VI-D); the online trainer holds none out
PAPER_MODEL = {"trend": False, "width": 1.0}  # Trainer options for the paper's networks alone (rbf.py: trend)


def physical_predict(model: OnboardModel, domain: Domain) -> Predict:
    """The model as the optimiser calls it: physical (n, dim) points -> (n, 2) [CL, CD]."""
    return lambda X: model.predict(domain.normalise(X))


class Trainer:
    """The trainer's step per measured sample: buffer it, then (from `min_samples` on) train one iteration."""

    def __init__(self, domain: Domain, sizes: Sequence[int] = (500, 940), seed: int = 0,
                 validation_fraction: float = 0.0, min_samples: int = MIN_SAMPLES,
                 capacity: int = CAPACITY, trend: bool = True, width: float = WIDTH) -> None:
        if not 0.0 <= validation_fraction < 1.0:
            raise ValueError(f"validation_fraction {validation_fraction} must be in [0, 1): something must train")
        if min_samples < 1:
            raise ValueError(f"min_samples {min_samples} must be >= 1")
        self.domain, self.validation_fraction, self.min_samples = domain, validation_fraction, min_samples
        self.model = OnboardModel(sizes, domain.dim, seed=seed, trend=trend, width=width)  # see rbf.py: trend
        self.buffer = ReplayBuffer(capacity, domain.dim, self.model.n_out, domain=domain, seed=seed)
        self.iterations = 0

    def add(self, x: np.ndarray, y: np.ndarray) -> dict | None:
        """Take one sample (x physical (dim,), y [CL, CD]); after training, that iteration's figures, else None.

        The figures: iteration, samples (in the buffer), train and validation (fold sizes), rmse_train and
        rmse_val ([CL, CD] after the iteration; rmse_val None while the validation fold is empty)."""
        self.buffer.add(x, y)
        if len(self.buffer) < self.min_samples:
            return None
        train, val = self.buffer.split(self.validation_fraction)
        if train.size == 0:
            return None  # every sample so far drew a validation key: nothing to learn from yet
        xn, y_all = self.domain.normalise(self.buffer.x), self.buffer.y
        self.model.train(xn[train], y_all[train])
        self.iterations += 1
        return {"iteration": self.iterations, "samples": len(self.buffer), "train": int(train.size),
                "validation": int(val.size), "rmse_train": self.model.rmse(xn[train], y_all[train]).tolist(),
                "rmse_val": self.model.rmse(xn[val], y_all[val]).tolist() if val.size else None}


def replay_training(samples: tuple[np.ndarray, np.ndarray], domain: Domain, sizes: Sequence[int] = (500, 940),
                    seed: int = 0, validation_fraction: float = HOLD_OUT, min_samples: int = MIN_SAMPLES,
                    trend: bool = True, width: float = WIDTH) -> tuple[OnboardModel, ReplayBuffer, list[dict]]:
    """Feed samples (x physical (n, dim), y (n, 2)) one by one through a `Trainer`, in order.

    Returns the trained model, its buffer and the history: `Trainer.add`'s figures of every iteration."""
    x, y = (np.asarray(a, float) for a in samples)
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y):
        raise ValueError(f"samples must be x (n, {domain.dim}) and y (n, 2) of one length, got {x.shape}, {y.shape}")
    trainer = Trainer(domain, sizes, seed, validation_fraction, min_samples, trend=trend, width=width)
    history = [r for r in (trainer.add(xi, yi) for xi, yi in zip(x, y)) if r is not None]
    return trainer.model, trainer.buffer, history


def predict_optima(model: OnboardModel, domain: Domain, CLts: Sequence[float], seed: int = 0) -> list[dict]:
    """The optimiser's search (search.py defaults) on the model for each target CL.

    Each dict: CLt, alpha (deg), u, z (mm at the actuators), CL_hat and CD_hat (the model's), J, feasible,
    and the search's stop reason, generations and seconds."""
    predict = physical_predict(model, domain)
    out = []
    for CLt in CLts:
        r = search(predict, float(CLt), domain, seed=seed)
        out.append({"CLt": float(CLt), "alpha": r.alpha, "u": r.u.tolist(), "z": domain.z(r.x).tolist(),
                    "CL_hat": r.CL, "CD_hat": r.CD, "J": r.J, "feasible": r.feasible, "stop": r.stop,
                    "generations": r.generations, "seconds": r.seconds})
    return out
