"""The trainer process (paper §III-D, Algorithm 1 "retrain"): every `opt.sample` trains the onboard model.

Each sample enters the replay buffer; from `min_samples` on, the two RBF networks train one iteration
(25 epochs of Adagrad, mini-batch 32) on every sample it has: on the rig each sample costs tunnel
time, so none is held out (validation_fraction 0; the report's Table II holds 25 % out in an offline
replay, as the paper's §VI-D). The model goes out as a versioned blob `trainer.model` (blob.py: the
model, the samples it has learnt and the domain it normalises over).

Each sample carries its id (the optimiser's record number): an id learnt already is skipped, so a sample
sent again (an optimiser resuming after a crash, or the stream's history served to a restarted trainer)
is learnt once. After each sample the trainer's whole state (buffer, networks, their optimiser and
random states, the ids) is saved atomically to `<opt.run_dir>/trainer.pkl`; a restarted trainer takes
it up there and publishes its model again.
"""

from __future__ import annotations

import json
import math
import pickle
import time
from pathlib import Path

import numpy as np

from dsim import Process, Var, journal
from processes.optimiser.domain import Domain
from processes.optimiser.offline import WIDTH
from processes.optimiser.offline import Trainer as Core

from .blob import pack_model


class Trainer(Process):
    rate = None
    nice = 10  # below the timed loops of the rig (dsim.runtime.Process.nice)
    inputs = ("opt.sample", "opt.run_dir")
    params = {
        "sizes": [500, 940],  # neurons of the CL and CD networks (paper §VI-B)
        "validation_fraction": 0.0,  # > 0 holds that share out of the model the optimiser searches
        "min_samples": 10,  # the first training waits for this many samples
        "capacity": 1000,  # replay buffer size (coverage replacement beyond it)
        "seed": 0,
        # a polynomial trend the networks learn on top of (rbf.py; false: the paper's networks alone)
        "trend": True,
        "width": WIDTH,  # the networks' initial radii, in neuron spacings
        "alpha_range": list(Domain.alpha),  # the domain the networks normalise over: as the optimiser's
        "u_range": list(Domain.u),
    }
    outputs = (
        Var("trainer.model", "bytes", kind="blob", description=".npz: OnboardModel.to_arrays() and trained_on"),
        Var("trainer.trained_on", "int64", description="samples the newest model has learnt"),
        Var("trainer.rmse", shape=(4,), nonfinite=True,
            description="RMSE of CL, CD on the training fold, then on the validation fold (NaN: none yet)"),
        Var("trainer.buffer_size", "int64", description="samples in the replay buffer"),
        Var("trainer.train_s", unit="s", description="time of the last training iteration"),
        Var("trainer.figures", "str", description="JSON of the last iteration: samples, folds, RMSE, seconds"),
    )

    @classmethod
    def check_params(cls, p):
        sizes = p["sizes"]
        if not (isinstance(sizes, list) and len(sizes) == 2 and all(isinstance(n, int) and n >= 1 for n in sizes)):
            raise ValueError(f"sizes = {sizes!r} must be two neuron counts (CL, CD)")
        if not 0 <= p["validation_fraction"] < 1:
            raise ValueError(f"validation_fraction = {p['validation_fraction']} must be in [0, 1)")
        if not (isinstance(p["min_samples"], int) and 1 <= p["min_samples"] <= p["capacity"]):
            raise ValueError(f"min_samples = {p['min_samples']} must be an integer in 1..capacity")
        if not isinstance(p["trend"], bool):
            raise ValueError(f"trend = {p['trend']!r} must be true or false")
        if not (isinstance(p["width"], (int, float)) and p["width"] > 0):
            raise ValueError(f"width = {p['width']!r} must be a positive number")
        Domain(tuple(p["alpha_range"]), tuple(p["u_range"]))

    def setup(self):
        p = self.p
        self.domain = Domain(tuple(p["alpha_range"]), tuple(p["u_range"]))
        self.state_file: Path | None = None  # <opt.run_dir>/trainer.pkl
        self._fresh()

    def _fresh(self) -> None:
        p = self.p
        self.core = Core(self.domain, tuple(p["sizes"]), p["seed"], p["validation_fraction"], p["min_samples"],
                         p["capacity"], trend=p["trend"], width=float(p["width"]))
        self.ids: set[int] = set()  # the samples learnt
        self.figures: dict | None = None  # those of the last training iteration

    @property
    def seen(self) -> int:
        return len(self.ids)

    def step(self):
        run_dir = self.value("opt.run_dir")  # written before the first sample: known when one arrives
        if run_dir and (self.state_file is None or self.state_file.parent != Path(run_dir)):
            self._open(Path(run_dir) / "trainer.pkl")
        learnt = False
        for s in self.take("opt.sample"):
            i, x, y = int(s.value[0]), s.value[1:1 + self.domain.dim], s.value[1 + self.domain.dim:]
            if i in self.ids:
                continue  # learnt already: sent again after a restart
            try:
                t = time.perf_counter()
                figures = self.core.add(x, y)
            except ValueError as exc:  # a bad sample is refused, the model and buffer stay as they were
                self.last_error = f"opt.sample #{s.seq} (id {i}) refused: {exc}"
                continue
            self.ids.add(i)
            learnt = True
            self.write("trainer.buffer_size", len(self.core.buffer))
            if figures is not None:
                self._publish(figures, time.perf_counter() - t)
        if learnt:
            self._save()

    def _publish(self, figures: dict, seconds: float) -> None:
        self.figures = figures
        blob = pack_model(self.core.model, self.seen, self.domain.alpha, self.domain.u)
        val = figures["rmse_val"] or [math.nan, math.nan]
        self.bus.write_many({"trainer.model": blob, "trainer.trained_on": self.seen,
                             "trainer.rmse": np.r_[figures["rmse_train"], val], "trainer.train_s": seconds,
                             "trainer.figures": json.dumps({**figures, "trained_on": self.seen,
                                                            "seconds": round(seconds, 4)})})

    def _open(self, path: Path) -> None:
        """A new run: start afresh, or take up the state a crashed trainer saved for it."""
        self.state_file = path
        self._fresh()
        if not path.is_file():
            return
        with open(path, "rb") as f:  # our own file, in the run's directory
            saved = pickle.load(f)
        self.core, self.ids = saved["core"], saved["ids"]
        print(f"trainer: took up {path}: {self.seen} samples learnt", flush=True)
        self.write("trainer.buffer_size", len(self.core.buffer))
        if saved["figures"] is not None:
            self._publish(saved["figures"], 0.0)

    def _save(self) -> None:
        if self.state_file is None:
            return
        journal.replace(self.state_file, pickle.dumps({"core": self.core, "ids": self.ids, "figures": self.figures},
                                                      protocol=pickle.HIGHEST_PROTOCOL))


PROCESS = Trainer
