"""The optimiser process: runs the test matrix (paper Table I) through the rig, as Algorithm 1.

Each sample: command opt.psi_ref = alpha - eps and opt.z_ref = z(u); wait until the turntable has
settled at it and the shape has settled at z_ref (control.settled), then `settle_s` more for the flow; average
balance.F over `average_s` (every 1 kHz sample, with a batch-means standard error); reduce to CL, CD
with alpha = psi + eps and q∞S; publish the sample on `opt.sample` for the trainer. Phases:
- baseline: a jig-shape sweep of table angles;
- misalignment: Algorithm 2 on that sweep gives eps; the sweep is reduced again with it and its
  samples inside the domain go to the trainer;
- wandering: space-filling pseudo-random (alpha, u) within the box and the TE limit;
- optimisation: for each sample the optimiser's method (methods.py, param `method`: "gp" by default,
  "rbf", "paper"; those two once the trainer's model has learnt every sample so far) proposes the
  next (alpha, u), which is measured; at the end of the phase the method's recommendation goes to recommendations.jsonl.
With the matrix's `zero`, wind-off zeros of the balance (before the first sample, then every `every`
samples; tunnel.V_set through the tunnel's set queryable) track its drifting zero, which is subtracted
before the reduction (reduction.ZeroDrift). The run's record goes to `runs/<id>/` (samples.jsonl,
zeros.jsonl, baseline.json, misalignment.json, wandering-<k>.json, training.jsonl, model.npz, run.json)
and, at the end, its report (report.py). The optimiser never reads truth.*.

Crashes lose nothing (issue 8): every record is journalled (journal.py) as it is made, and an optimiser
that `dsim up` restarts resumes the unfinished run of its launch at the sample it was taking; a new launch
takes up a run that an earlier one left unfinished with `dsim up --resume RUN`. The
trainer gets every recorded sample again (it keeps each sample id once), a zero cut short is taken
again with the wind set point it saved, and an average during which the rig was disturbed (a safe
state, the controller holding, the wind's set point written, a pause in balance.F: a process restarting)
is taken again.
"""

from __future__ import annotations

import json
import math
import os
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from dsim import Process, Var, journal
from dsim.spec import NoAnswer
from processes.trainer.blob import unpack_model
from processes.trainer.rbf import OnboardModel
from processes.wing.geometry import CHORD_M, N_ACTUATORS, SPAN_M

from .domain import Domain
from .matrix import Matrix, Phase, load_matrix
from .methods import DEFAULT as DEFAULT_METHOD
from .methods import METHODS
from .methods import make as make_method
from .misalignment import estimate_misalignment
from .reduction import RunningMean, ZeroDrift, coefficients, dynamic_pressure
from .wander import wander

V_OFF = 0.2  # m/s: the wind counts as off (a wind-off zero) below this
V_BACK = 0.01  # the wind is back on within this fraction of its set point
SAMPLE_FIELDS = ("i", "alpha", "u1", "u2", "u3", "u4", "u5", "CL", "CD")  # i: the record's id
BALANCE_GAP_S = 0.05  # balance.F silent this long within an average: the average is taken again
RETRIES = 5  # disturbed averages of one sample before the optimiser gives up
# what must not be written while a sample is averaged, nor its owner restart (a new incarnation): the
# actuators' safe states, the controller's status, the wind's set point. Each is written only when it changes.
WATCH_SAMPLE = ("servos.safe", "table.safe", "control.status", "tunnel.V_set")
WATCH_ZERO = ("tunnel.V_set",)


class Disturbed(Exception):
    """The rig changed during an average (the message says how): the average is taken again."""


class Optimiser(Process):
    rate = None
    commands = ("opt.psi_ref", "opt.z_ref")  # confirmed while the experiment runs: silent, the table stops
    inputs = ("balance.F", "table.psi", "table.target", "table.settled", "tunnel.V", "tunnel.rho", "tunnel.V_set",
              "vision.z",
              "control.z_ref", "control.settled", "control.status", "trainer.model", "trainer.figures",
              "servos.safe", "table.safe")
    params = {
        "matrix": "matrices/quick.yaml",  # the test matrix (relative paths: from the working directory)
        "runs_dir": "runs",  # runs/<id>/ gets the record and the report
        "area_m2": SPAN_M * CHORD_M,  # the half wing's reference area S
        "alpha_range": list(Domain.alpha),  # the domain: alpha (deg) ...
        "u_range": list(Domain.u),  # ... and each virtual input (mm)
        "z_max_mm": 10.0,  # the TE limit
        "timeout_s": 60.0,  # longest wait for the table, the shape or a model
        "report": True,  # write report.md and the figures at the end
        "seed": 0,  # CMA-ES
        "method": DEFAULT_METHOD,  # how the optimisation samples are chosen (methods.py: gp, rbf, paper)
    }
    outputs = (
        Var("opt.psi_ref", unit="deg", limits=(-20.0, 20.0), description="table angle reference: alpha - eps"),
        Var("opt.z_ref", shape=(N_ACTUATORS,), unit="mm", limits=(-10.0, 10.0),
            description="TE displacement reference at the actuators: z(u), eq. 2"),
        Var("opt.u", shape=(5,), unit="mm", description="virtual shape inputs of the sample"),
        Var("opt.alpha", unit="deg", nonfinite=True, description="commanded angle of attack (NaN in the sweep)"),
        Var("opt.phase", "str", description="baseline, misalignment, wandering, optimisation, zero or done"),
        Var("opt.iteration", "int64", description="samples measured so far"),
        Var("opt.CLt", nonfinite=True, description="target lift coefficient (NaN outside optimisation)"),
        Var("opt.eps", unit="deg", description="turntable misalignment estimate (Algorithm 2)"),
        Var("opt.sample", shape=(len(SAMPLE_FIELDS),), kind="stream",
            description="a measured sample for the trainer: " + ", ".join(SAMPLE_FIELDS) + " (i: its id)"),
        Var("opt.prediction", shape=(2,), nonfinite=True, description="the model's CL, CD at the commanded point"),
        Var("opt.progress", "str", description="JSON: phase, sample i of n, ETA, last CL and CD"),
        Var("opt.run_dir", "str", description="the run's directory: its record, report and recording"),
    )

    @classmethod
    def check_params(cls, p):
        load_matrix(p["matrix"])  # a matrix error names the phase and key
        Domain(tuple(p["alpha_range"]), tuple(p["u_range"]), 5, float(p["z_max_mm"]))
        if p["method"] not in METHODS:
            raise ValueError(f"method = {p['method']!r} is not one of {', '.join(METHODS)}")
        for key in ("area_m2", "timeout_s"):
            if not p[key] > 0:
                raise ValueError(f"{key} = {p[key]} must be > 0")

    def setup(self):
        p = self.p
        self.matrix: Matrix = load_matrix(p["matrix"])
        self.domain = Domain(tuple(p["alpha_range"]), tuple(p["u_range"]), 5, float(p["z_max_mm"]))
        self.eps = 0.0
        self.count = 0  # samples measured
        self.taught: set[int] = set()  # ids of the samples given to the trainer (and to the method)
        self.method = make_method(p["method"], self.domain, p["seed"], model=lambda: self.model)
        self.samples: list[dict] = []
        self.drift = ZeroDrift(3)  # the balance's zero from wind-off zeros (matrix `zero`; none: no correction)
        self.since_zero = 0 if self.matrix.zero is None else self.matrix.zero.every  # the first is due at once
        self.V_on: float | None = None  # the wind's set point, kept while a zero has it off
        self.phase_no = 0
        self.model: OnboardModel | None = None
        self._model_key = self._figures_key = None
        self._trained_on = -1
        self.t0 = time.monotonic()
        self.dir = self._resumable()
        if self.dir is not None:
            self._restore()
        else:
            run_id = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S") + f"-{os.getpid()}"
            self.dir = Path(p["runs_dir"]) / run_id
            self.dir.mkdir(parents=True, exist_ok=False)
            journal.dump(self.dir / "run.json", {
                "id": run_id, "started": datetime.now(timezone.utc).isoformat(), "matrix": self.matrix.source,
                "session": self.bus.session_name, "launch": os.environ.get("DSIM_LAUNCH"),
                "domain": {"alpha": list(self.domain.alpha), "u": list(self.domain.u), "q": self.domain.q,
                           "z_max": self.domain.z_max},
                "area_m2": p["area_m2"], "method": p["method"], "seed": p["seed"]})
            self.say(f"run {run_id}: {self.matrix.name}, {self.matrix.samples} samples, record in {self.dir}")
        self.count0 = self.count  # for the ETA: the samples measured by this incarnation
        self.write("opt.run_dir", str(self.dir))
        self.write("opt.eps", self.eps)
        self.write("opt.CLt", math.nan)

    # --- resuming after a crash
    def _resumable(self) -> Path | None:
        """The run `dsim up --resume RUN` names, else the unfinished run of this launch that a crashed optimiser
        left, when `dsim up` restarted us."""
        launch = os.environ.get("DSIM_LAUNCH")
        runs = Path(self.p["runs_dir"])
        if os.environ.get("DSIM_RESUME"):
            return self._named_run(os.environ["DSIM_RESUME"], runs, launch)
        if not (launch and int(os.environ.get("DSIM_RESTART", "0")) > 0 and runs.is_dir()):
            return None
        for d in sorted(runs.iterdir(), reverse=True):
            run = journal.load(d / "run.json") if d.is_dir() else None
            if run and run.get("launch") == launch and "finished" not in run and run["matrix"] == self.matrix.source:
                return d
        return None

    def _named_run(self, name: str, runs: Path, launch: str | None) -> Path:
        """The unfinished run `name` (an id in runs, or a folder), made this launch's; ValueError naming what
        is wrong with it otherwise."""
        d = Path(name) if Path(name).is_dir() else runs / name
        run = journal.load(d / "run.json")
        if run is None:
            raise ValueError(f"--resume {name}: no run there (no {d / 'run.json'})")
        if "finished" in run:
            raise ValueError(f"--resume {name}: that run finished at {run['finished']}")
        if run["matrix"] != self.matrix.source:
            raise ValueError(f"--resume {name}: that run's test matrix is not {self.p['matrix']}'s")
        if run.get("launch") != launch:  # a restart later in this launch finds it as its own
            journal.dump(d / "run.json", {**run, "launch": launch,
                                          "launches": [*run.get("launches", []), run.get("launch")]})
        return d

    def _restore(self) -> None:
        """Take up the run in self.dir: its samples, zeros, eps and the wind's set point."""
        self.samples = journal.read(self.dir / "samples.jsonl")
        self.count = len(self.samples)
        zeros = journal.read(self.dir / "zeros.jsonl")
        for k, z in enumerate(zeros):
            if k and z.get("launch") != zeros[k - 1].get("launch"):
                self.drift.restart()
            self.drift.add(z["t"], np.array(z["F"]))
        # a launch since the last zero started the rig afresh (`dsim up --resume`): its zero may have jumped
        relaunched = bool(zeros) and zeros[-1].get("launch") != os.environ.get("DSIM_LAUNCH")
        if relaunched:
            self.drift.restart()
        wind = journal.load(self.dir / "wind.json") or {}
        cut = wind.get("zero", 0) > len(zeros)  # a zero begun and not recorded: the wind may still be off
        self.V_on = wind["V_on"] if cut else None
        if self.matrix.zero is not None:  # a zero cut short, or a rig started afresh, is zeroed before the next sample
            fresh = cut or not zeros or relaunched
            self.since_zero = self.matrix.zero.every if fresh else self.count - zeros[-1]["before_sample"]
        mis = journal.load(self.dir / "misalignment.json")
        self.eps = mis["eps"] if mis else 0.0
        self.say(f"resuming run {self.dir.name} at sample {self.count}/{self.matrix.samples} "
                 f"({len(zeros)} zeros, eps {self.eps:+.3f} deg)")

    def _reteach(self) -> None:
        """Give the trainer every sample it should have, in the order it first had them; it keeps each id once."""
        if (self.dir / "misalignment.json").is_file():
            self._teach_baseline()
        for r in self.samples:
            if r["phase"] != "baseline":
                self._teach(r["i"], np.r_[r["alpha"], r["u_cmd"]], r["CL"], r["CD"], r["t_average"])

    def _done_in(self, k: int) -> int:
        """Samples of phase k recorded so far."""
        return sum(r.get("phase_no") == k for r in self.samples)

    # --- the experiment
    def run(self):
        self._reteach()
        for k, phase in enumerate(self.matrix.phases):
            if not self.running:
                return
            self.phase_no, done = k, self._done_in(k)
            if done >= phase.measures and (phase.kind != "misalignment" or (self.dir / "misalignment.json").is_file()):
                continue  # done before a restart
            self.write("opt.phase", phase.kind)
            self.write("opt.CLt", phase.CLt if phase.CLt is not None else math.nan)
            getattr(self, f"_{phase.kind}")(phase, done)
        if not self.running:
            return
        self.write("opt.phase", "done")
        self.bus.end_step()
        self._finish()

    def _baseline(self, phase: Phase, done: int) -> None:
        for psi in phase.psi[done:]:
            if not self._sample(phase, psi, np.zeros(5), alpha_cmd=None):
                return

    def _misalignment(self, phase: Phase, done: int) -> None:
        jig = [s for s in self.samples if s["phase"] == "baseline"]
        F = np.array([s["F"] for s in jig])
        q = np.array([s["q"] for s in jig])
        est = estimate_misalignment(np.array([s["psi"] for s in jig]), F[:, 0], F[:, 1], q, self.p["area_m2"],
                                    phase.alpha0_theory)
        self.eps = float(est.eps)
        self.write("opt.eps", self.eps)
        self._teach_baseline()
        # the phase's mark of completion: written last, so that a crash before it repeats the phase
        journal.dump(self.dir / "misalignment.json", {
            "eps": self.eps, "iterations": est.iterations, "alpha0": est.alpha0, "slope": est.slope,
            "residual": est.residual, "alpha0_theory": phase.alpha0_theory})
        self.say(f"misalignment: eps = {self.eps:+.3f} deg ({est.iterations} iterations, "
                 f"zero-lift alpha {est.alpha0:+.3f} deg)")

    def _teach_baseline(self) -> None:
        """The sweep reduced again with eps (baseline.json); the samples inside the domain go to the trainer."""
        points = []
        for s in (s for s in self.samples if s["phase"] == "baseline"):
            alpha = s["psi"] + self.eps
            CL, CD = coefficients(s["F"][0], s["F"][1], alpha, s["q"], self.p["area_m2"])
            points.append({"psi": s["psi"], "alpha": alpha, "CL": float(CL), "CD": float(CD)})
            if self.domain.alpha[0] <= alpha <= self.domain.alpha[1]:
                self._teach(s["i"], np.r_[alpha, np.zeros(5)], CL, CD, s["t_average"])
        journal.dump(self.dir / "baseline.json", {"eps": self.eps, "points": points})

    def _wandering(self, phase: Phase, done: int) -> None:
        path = self.dir / f"wandering-{self.phase_no}.json"
        if not path.is_file():  # the points are drawn once per run: a restart takes up the same list
            bounds = None if phase.bounds is None else (np.array([b[0] for b in phase.bounds]),
                                                         np.array([b[1] for b in phase.bounds]))
            here = np.r_[self.value("table.psi", 0.0) + self.eps, np.zeros(5)]
            X = wander(self.domain, phase.samples, phase.seed, bounds=bounds, fraction=phase.fraction,
                       start=np.clip(here, self.domain.lo, self.domain.hi))
            journal.dump(path, {"x": X.tolist()})
        for x in np.array(journal.load(path)["x"])[done:]:
            if not self._sample(phase, x[0] - self.eps, x[1:], alpha_cmd=x[0]):
                return

    def _optimisation(self, phase: Phase, done: int) -> None:
        for k in range(done, phase.samples):
            # Algorithm 1 retrains, then searches: a method on the trainer's networks waits for the model of
            # every sample so far; the others go on (the final model, in _finish, learns them all anyway)
            if self.method.uses_trainer and self._newest_model() is None:
                return
            t = time.perf_counter()
            x = self.method.propose(phase.CLt, self.count)
            search_s = time.perf_counter() - t
            CL, CD = (float(v) for v in self.method.predict(x[None])[0])
            self.write("opt.prediction", np.array([CL, CD]))
            if not self._sample(phase, x[0] - self.eps, x[1:], alpha_cmd=float(x[0]), prediction=(CL, CD),
                                search_s=search_s):
                return
        x = self.method.recommend(phase.CLt)
        CL, CD = (float(v) for v in self.method.predict(x[None])[0])
        journal.append(self.dir / "recommendations.jsonl", {  # a line per optimisation phase (one per CLt)
            "phase_no": self.phase_no, "method": self.method.name, "CLt": phase.CLt, "alpha": float(x[0]),
            "u": x[1:].tolist(),
            "z": self.domain.z(x).tolist(), "CL_hat": CL, "CD_hat": CD,
            **self.method.record()})
        self.say(f"{self.method.name} recommends alpha {x[0]:+.2f} deg, u [{', '.join(f'{v:+.2f}' for v in x[1:])}] mm "
                 f"at CLt {phase.CLt} (model: CL {CL:.4f}, CD {CD:.5f})")

    # --- one sample
    def _sample(self, phase: Phase, psi_ref: float, u: np.ndarray, alpha_cmd: float | None,
                prediction: tuple[float, float] | None = None, search_s: float | None = None) -> bool:
        if self.matrix.zero is not None and self.since_zero >= self.matrix.zero.every:
            if not self._zero():
                return False
            self.write("opt.phase", phase.kind)
        t_start = time.monotonic()
        u = np.asarray(u, float)
        z_ref = np.clip(u @ self.domain.B, -self.domain.z_max, self.domain.z_max)
        self.bus.write_many({"opt.psi_ref": float(psi_ref), "opt.z_ref": z_ref, "opt.u": u,
                             "opt.alpha": math.nan if alpha_cmd is None else float(alpha_cmd)})
        self.bus.end_step()
        m, averages = self._measure(lambda: self._table_at(psi_ref) and self._shape_at(z_ref) and self._rig_ok(),
                                    f"sample {self.count}: the table at {psi_ref:+.3f} deg and the shape taken",
                                    phase.settle_s, phase.average_s, WATCH_SAMPLE)
        if m is None:
            return False
        F_zero = self.drift.offset(m["t"])
        F, F_se, psi = m["F"] - F_zero, m["F_se"], m["psi"]
        V, rho = m["V"], m["rho"]
        alpha, q = psi + self.eps, float(dynamic_pressure(V, rho))
        CL, CD = (float(c) for c in coefficients(F[0], F[1], alpha, q, self.p["area_m2"]))
        a, qS = math.radians(alpha), q * self.p["area_m2"]
        if not qS > 0:
            raise RuntimeError(f"sample {self.count}: no wind (V = {V:.3f} m/s): is the tunnel running, its V_set on?")
        CL_se = math.hypot(math.sin(a) * F_se[0], math.cos(a) * F_se[1]) / qS  # linearised: F -> (L, D)
        CD_se = math.hypot(math.cos(a) * F_se[0], math.sin(a) * F_se[1]) / qS
        record = {"i": self.count, "phase": phase.kind, "phase_no": self.phase_no,
                  "phase_index": sum(s["phase"] == phase.kind for s in self.samples), "CLt": phase.CLt,
                  "psi_ref": float(psi_ref), "alpha_cmd": alpha_cmd, "u_cmd": u.tolist(), "z_ref": z_ref.tolist(),
                  "psi": psi, "eps": self.eps, "alpha": alpha, "F": F.tolist(), "F_se": F_se.tolist(),
                  "F_zero": F_zero.tolist(), "t_average": m["t"], "V": V,
                  "rho": rho, "q": q, "CL": CL, "CD": CD, "CL_se": CL_se, "CD_se": CD_se,
                  "z_meas": m["z"],
                  "prediction": list(prediction) if prediction else None,
                  "model_version": self._model_key and self._model_key[1], "search_s": search_s,
                  "t": time.time(), "duration_s": time.monotonic() - t_start, "averages": averages}
        self.samples.append(record)
        journal.append(self.dir / "samples.jsonl", record)  # recorded, then taught: a restart teaches it again
        self.count += 1
        self.since_zero += 1
        if phase.kind != "baseline":  # the sweep is taught once eps is known (misalignment)
            self._teach(record["i"], np.r_[alpha, u], CL, CD, m["t"])
        self._progress(phase, record)
        return True

    def _measure(self, ready, what: str, settle_s: float, average_s: float,
                 watch: tuple[str, ...]) -> tuple[dict | None, int]:
        """Wait until ready(), settle_s more, then `_average` over average_s; a disturbed average is taken again,
        RETRIES times at most. Returns the average (None when stopping) and the number of averages taken."""
        for attempt in range(1, RETRIES + 2):
            if not self._until(ready, what):
                return None, attempt
            marks = self._marks(watch)  # from here on, through the settling and the average
            try:
                return (self._average(average_s, marks) if self.sleep(settle_s) else None), attempt
            except Disturbed as exc:
                self.say(f"{what}: {exc}; averaging again ({attempt}/{RETRIES})")
        raise RuntimeError(f"{what}: the rig was disturbed in {RETRIES + 1} averages in a row")

    def _rig_ok(self) -> bool:
        """Neither actuator in its safe state, and the controller tracking."""
        return (self.value("servos.safe", "") == "" and self.value("table.safe", "") == ""
                and str(self.value("control.status", "tracking")).startswith("tracking"))

    def _marks(self, names: tuple[str, ...]) -> dict[str, tuple[int, int] | None]:
        """The (incarnation, seq) of each variable: a later difference is a write, or its owner restarted."""
        return {n: (s.incarnation, s.seq) if (s := self.read(n)) is not None else None for n in names}

    def _average(self, seconds: float, marks: dict[str, tuple[int, int] | None]) -> dict | None:
        """Average balance.F (with its standard error), vision.z, table.psi and the tunnel's V, rho over
        `seconds`; t is the window's middle (time.time()). None when stopping. Disturbed when a variable of
        `marks` changes or balance.F pauses for BALANCE_GAP_S (the balance restarting, or a frame lost)."""
        forces, z_sum, n_z, psi_sum, V_sum, rho_sum, n = RunningMean(3), np.zeros(N_ACTUATORS), 0, 0.0, 0.0, 0.0, 0
        self.take("balance.F")  # what came before the window
        t0 = last = time.time_ns()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if not self.sleep(min(0.1, max(0.0, end - time.monotonic()))):
                return None
            samples = self.take("balance.F")
            t = np.array([last] + [s.t_ns for s in samples] + ([time.time_ns()] if time.monotonic() >= end else []))
            if np.max(np.diff(t), initial=0) > BALANCE_GAP_S * 1e9:
                raise Disturbed(f"balance.F paused for {np.max(np.diff(t)) / 1e6:.0f} ms")
            last = int(t[-1])
            changed = [name for name, mark in self._marks(tuple(marks)).items() if mark != marks[name]]
            if changed:
                raise Disturbed(f"{', '.join(changed)} changed ({', '.join(repr(self.value(c)) for c in changed)})")
            if samples:
                forces.add(np.array([s.value for s in samples]))
            z = self.value("vision.z")
            if z is not None and np.all(np.isfinite(z)):
                z_sum, n_z = z_sum + z, n_z + 1
            psi_sum, V_sum, rho_sum, n = (psi_sum + self.value("table.psi"), V_sum + self.value("tunnel.V"),
                                          rho_sum + self.value("tunnel.rho"), n + 1)
        if forces.n < 2:
            raise RuntimeError(f"no balance.F samples in {seconds} s: is the balance running?")
        return {"F": forces.mean, "F_se": forces.stderr, "t": 0.5 * (t0 * 1e-9 + time.time()), "psi": psi_sum / n,
                "V": V_sum / n, "rho": rho_sum / n, "z": (z_sum / n_z).tolist() if n_z else None}

    def _zero(self) -> bool:
        """A wind-off zero of the balance (matrix `zero`): wind off, average, wind back on at its set point."""
        zero = self.matrix.zero
        if not self._until(lambda: self.value("tunnel.V_set") is not None and self.value("tunnel.V") is not None,
                           "the tunnel (tunnel.V_set and tunnel.V)"):
            return False
        # the set point to come back to, kept with the run: a zero cut short by a crash is taken again with it
        V_on = self.V_on if self.V_on is not None else float(self.value("tunnel.V_set"))
        journal.dump(self.dir / "wind.json", {"V_on": V_on, "zero": len(self.drift.t) + 1})
        self.write("opt.phase", "zero")
        self.bus.end_step()

        def wind(V: float) -> bool:  # set again if the tunnel restarts meanwhile (its V_set back at its default)
            return self.value("tunnel.V_set") == V or self._set("tunnel.V_set", V)
        m, _ = self._measure(lambda: wind(0.0) and self.value("tunnel.V") <= V_OFF,
                             f"zero {len(self.drift.t) + 1}: the wind off (tunnel.V <= {V_OFF} m/s)",
                             zero.settle_s, zero.average_s, WATCH_ZERO)
        if m is None or not (self._until(lambda: wind(V_on) and abs(self.value("tunnel.V") - V_on) <= V_BACK * V_on,
                                         f"the wind back at {V_on:g} m/s") and self.sleep(zero.settle_s)):
            return False
        self.drift.add(m["t"], m["F"])
        self.since_zero, self.V_on = 0, None
        record = {"zero": len(self.drift.t), "t": m["t"], "F": m["F"].tolist(), "F_se": m["F_se"].tolist(),
                  "V": m["V"], "before_sample": self.count, "launch": os.environ.get("DSIM_LAUNCH")}
        journal.append(self.dir / "zeros.jsonl", record)
        self.say(f"wind-off zero {len(self.drift.t)}: F = [{', '.join(f'{v:+.3f}' for v in m['F'])}] "
                 f"± [{', '.join(f'{v:.3f}' for v in m['F_se'])}] (V {m['V']:.2f} m/s)")
        return True

    def _set(self, name: str, value: float) -> bool:
        """Ask the owner to set `name`; False (said, and tried again by the caller) when it does not answer:
        a restarting tunnel, say. A refusal raises."""
        try:
            self.request_set(name, value)
            return True
        except NoAnswer as exc:
            self.say(f"{exc}; asking again")
            return False

    def _table_at(self, psi_ref: float) -> bool:
        target = self.value("table.target")
        return target is not None and abs(target - psi_ref) <= 1e-6 and bool(self.value("table.settled"))

    def _shape_at(self, z_ref: np.ndarray) -> bool:
        """The controller has taken z_ref and the shape has settled there (control.settled)."""
        z = self.value("control.z_ref")
        return z is not None and np.allclose(z, z_ref, atol=1e-9) and bool(self.value("control.settled"))

    def _until(self, ready, what: str) -> bool:
        """Wait (bounded) until ready(); False when stopping; TimeoutError names what did not happen."""
        end = time.monotonic() + self.p["timeout_s"]
        while self.running:
            self._note_training()
            if ready():
                return True
            if time.monotonic() > end:
                raise TimeoutError(f"waited {self.p['timeout_s']:g} s for {what}: table.target "
                                   f"{self.value('table.target')}, table.settled {self.value('table.settled')}, "
                                   f"control.settled {self.value('control.settled')}, "
                                   f"control.status {self.value('control.status')!r}")
            self.sleep(0.02)
        return False

    # --- the trainer
    def _teach(self, i: int, x: np.ndarray, CL: float, CD: float, t: float) -> None:
        """Sample i (its record's id; t its average's time) to the trainer, which learns each id once, and to
        the method."""
        self.write("opt.sample", np.r_[i, x, CL, CD])
        self.bus.end_step()
        if i not in self.taught:
            self.method.add(x, np.array([CL, CD]), t)
        self.taught.add(i)

    def _newest_model(self) -> OnboardModel | None:
        """The newest model that has learnt every sample sent so far (Algorithm 1: retrain, then search)."""
        n = len(self.taught)
        if not self._until(lambda: self._load_model() >= n, f"a model trained on all {n} samples (is the trainer running?)"):
            return None
        return self.model

    def _load_model(self) -> int:
        """Take a new trainer.model blob if there is one; the samples the model in hand has learnt (-1: none)."""
        s = self.read("trainer.model")
        if s is not None and (s.incarnation, s.seq) != self._model_key:  # a restarted trainer counts from 1 again
            self._model_key = (s.incarnation, s.seq)
            blob = unpack_model(s.value)
            if (blob.alpha, blob.u) != (self.domain.alpha, self.domain.u):
                raise ValueError(f"trainer.model normalises over alpha {blob.alpha}, u {blob.u}, this optimiser "
                                 f"over {self.domain.alpha}, {self.domain.u}: give both the same ranges")
            self.model, self._trained_on = blob.model, blob.trained_on
        return self._trained_on

    def _note_training(self) -> None:
        """Keep the trainer's figures of each new model (training.jsonl)."""
        s = self.read("trainer.figures")
        if s is None or (s.incarnation, s.seq) == self._figures_key:
            return
        self._figures_key = (s.incarnation, s.seq)
        fig = json.loads(s.value)
        journal.append(self.dir / "training.jsonl", {
            "version": s.seq, "trained_on": fig["trained_on"], "buffer_size": fig["samples"], "n_train": fig["train"],
            "n_val": fig["validation"], "rmse_train": fig["rmse_train"],
            "rmse_val": fig["rmse_val"] or [None, None],  # none held out: the trainer learns every sample
            "seconds": fig["seconds"], "t": time.time()})

    # --- record and progress
    def _progress(self, phase: Phase, s: dict) -> None:
        done, total = self.count, self.matrix.samples
        elapsed = time.monotonic() - self.t0
        here = done - self.count0  # measured by this incarnation: the ETA's pace
        eta = elapsed / here * (total - done) if here else math.nan
        info = {"phase": phase.kind, "i": done, "n": total, "eta_s": round(eta, 1), "CL": round(s["CL"], 4),
                "CD": round(s["CD"], 5)}
        self.write("opt.iteration", done)
        self.write("opt.progress", json.dumps(info))
        self.bus.end_step()
        pred = "" if s["prediction"] is None else f"  (model {s['prediction'][0]:.3f} / {s['prediction'][1]:.5f})"
        self.say(f"{phase.kind:12s} {done:3d}/{total}  ETA {int(eta // 60)}m{int(eta % 60):02d}s  "
                 f"alpha {s['alpha']:+6.2f}  CL {s['CL']:+.4f} ± {s['CL_se']:.4f}  CD {s['CD']:.5f}{pred}")

    def _finish(self) -> None:
        if self.taught:  # the final model has learnt the last sample too
            self._newest_model()
        self._note_training()
        s = self.read("trainer.model")
        if s is not None:
            (self.dir / "model.npz").write_bytes(s.value)
        summary = {}
        if self.p["report"]:
            from .report import write_report
            summary = write_report(self.dir)
        run = journal.load(self.dir / "run.json")
        journal.dump(self.dir / "run.json", {**run, "finished": datetime.now(timezone.utc).isoformat()})
        self.say(f"done in {time.monotonic() - self.t0:.0f} s: {self.dir}"
                 + (f" (report: {self.dir / 'report.md'})" if summary else ""))

    def say(self, text: str) -> None:
        print(f"optimiser: {text}", flush=True)


PROCESS = Optimiser
