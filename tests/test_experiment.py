"""The experiment (paper Table I, Algorithm 1) through the real processes: a tiny test matrix on the whole
simulated rig, the trainer and the optimiser as the job. Its own module, so that it never overlaps the
module-scoped rig of test_rig.py on a 2-core machine."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from dsim import journal
from dsim.recording import read_recording
from processes.optimiser.matrix import MatrixError, parse_matrix
from processes.optimiser.process import Optimiser
from processes.optimiser.reduction import ZeroDrift
from tests.conftest import wait_for
from tests.test_rig import TWINS

TINY = """\
name: tiny
settle_s: 0.2
average_s: 0.4
zero: {every: 4, settle_s: 0.1, average_s: 0.4}
phases:
  - baseline: {psi: [-8, -6, -4, -2, 0, 2]}
  - misalignment: {alpha0_theory: -6.246}
  - wandering: {samples: 8, seed: 3, fraction: 0.5}
  - optimisation: {CLt: 0.5, samples: 2}
"""


SHORT = TINY.replace("wandering: {samples: 8,", "wandering: {samples: 4,").replace("samples: 2}", "samples: 1}")


def experiment(tmp_path, matrix: str, twins: str, control: str, extra: str = "") -> str:
    """The processes (hosts.yaml text) of an experiment on `matrix` (written to tmp_path/tiny.yaml, runs to
    tmp_path/runs): the `twins`, vision, control with params `control`, the trainer, recorder and optimiser."""
    (tmp_path / "tiny.yaml").write_text(matrix)
    runs = tmp_path / "runs"
    return twins.rstrip(" ") + f"""\
    vision: {{module: processes.vision}}
    control: {{module: processes.control, params: {{{control}}}}}
    {extra}trainer: {{module: processes.trainer, params: {{sizes: [20, 30], min_samples: 4}}}}
    recorder: {{module: processes.recorder, params: {{runs_dir: {runs}}}}}
    optimiser:
      module: processes.optimiser
      job: true
      params: {{matrix: {tmp_path / 'tiny.yaml'}, runs_dir: {runs}}}
    """


def zero_taken_off(zeros: list[dict], sample: dict) -> list[float]:
    """The balance zero the optimiser should have taken off a sample: the drift of the zeros before it."""
    drift = ZeroDrift(3)
    for z in zeros:
        if z["before_sample"] <= sample["i"]:
            drift.add(z["t"], z["F"])
    return drift.offset(sample["t_average"]).tolist()


def test_a_tiny_matrix_runs_through_the_processes_and_reports(up, tmp_path):
    runs = tmp_path / "runs"
    # a balance that drifts fast (0.05 N/s: about 2 N over the run) and a tunnel that stops and starts in
    # a fraction of a second, so that the wind-off zeros (one before every 4 samples) have work to do
    twins = TWINS.replace("drift_per_s: [0.0, 0.0, 0.0]", "drift_per_s: [0.05, 0.05, 0.0]").replace(
        "tunnel: {module: processes.tunnel}", "tunnel: {module: processes.tunnel, params: {tau_s: 0.1}}")
    assert twins != TWINS
    u = up(experiment(tmp_path, TINY, twins, "stale_s: 0.5"), session="exptest")  # slack for a loaded CI machine
    assert u.proc.wait(timeout=180) == 0, u.output()
    (run,) = [d for d in runs.iterdir() if d.is_dir()]
    samples = [json.loads(line) for line in (run / "samples.jsonl").read_text().splitlines()]
    assert [s["phase"] for s in samples] == ["baseline"] * 6 + ["wandering"] * 8 + ["optimisation"] * 2
    zeros = [json.loads(line) for line in (run / "zeros.jsonl").read_text().splitlines()]
    assert [z["before_sample"] for z in zeros] == [0, 4, 8, 12] and all(z["V"] < 0.5 for z in zeros)
    t, Fx = np.array([z["t"] for z in zeros]), np.array([z["F"][0] for z in zeros])
    assert np.polyfit(t, Fx, 1)[0] == pytest.approx(0.05, rel=0.25)  # the zeros see the drift
    for s in samples:  # each sample has the zero of its time, from the zeros before it, taken off
        assert s["F_zero"] == pytest.approx(zero_taken_off(zeros, s))
    eps = json.loads((run / "misalignment.json").read_text())["eps"]
    assert abs(eps - 1.6) < 0.3  # the turntable twin's hidden eps_true, from 6 points of 0.4 s
    for s in samples[6:]:  # commanded through eps: the table went to alpha - eps
        assert s["psi_ref"] == pytest.approx(s["alpha_cmd"] - eps)
        assert np.max(np.abs(s["z_ref"])) <= 10.0
        # the shape is realised, up to an end station that a steep shape drives to its servo's 25°
        assert s["z_meas"] is not None and np.median(np.abs(np.subtract(s["z_meas"], s["z_ref"]))) < 0.2
    opt = samples[-2:]
    assert all(s["prediction"] is not None for s in opt)  # gp proposes on its own model, not the trainer's
    assert all(abs(s["CL"] - 0.5) < 0.3 for s in opt)  # a model of 14 samples aims roughly
    (rec,) = [json.loads(line) for line in (run / "recommendations.jsonl").read_text().splitlines()]
    assert rec["method"] == "gp" and rec["CLt"] == 0.5 and np.max(np.abs(rec["z"])) <= 10.0 + 1e-9
    training = [json.loads(line) for line in (run / "training.jsonl").read_text().splitlines()]
    taught = sum(-6.0 <= s["psi"] + eps <= 8.0 for s in samples[:6]) + 8 + 2  # the sweep inside the domain
    assert training and training[-1]["trained_on"] == taught  # the final model has learnt every sample
    for name in ("report.md", "summary.json", "model.npz", "baseline.json", "fig12_polar.png", "fig_zero_drift.png"):
        assert (run / name).stat().st_size > 0, name
    assert json.loads((run / "summary.json").read_text())["zeros"]["count"] == 4
    assert "## Balance zero (wind-off zeros)" in (run / "report.md").read_text()
    out = u.output()
    assert "optimiser: done" in out and " crashed" not in out, out[out.find(" crashed") - 2000:][:6000]  # none died
    recorded = read_recording(str(run / "recording.mcap"))  # moved into the run when the session stopped
    assert len(recorded["opt.sample"]) == taught and len(recorded["balance.F"]) > 1000 * 0.4 * 16


def test_a_run_stopped_with_its_launch_is_taken_up_by_dsim_up_resume(up, tmp_path):
    assert parse_matrix(yaml.safe_load(SHORT)).samples == 11
    runs = tmp_path / "runs"
    hosts = experiment(tmp_path, SHORT, TWINS, "stale_s: 0.5")

    def recorded() -> int:  # lines, not journal.read: that cuts off a line the optimiser is writing
        return sum(p.read_bytes().count(b"\n") for p in runs.glob("*/samples.jsonl"))

    first = up(hosts, session="resume")
    wait_for(lambda: recorded() >= 7, 120, interval=0.2, what="7 samples\n" + first.output())
    first.stop()
    (run,) = [d for d in runs.iterdir() if d.is_dir()]
    before, info = journal.read(run / "samples.jsonl"), journal.load(run / "run.json")
    assert "finished" not in info
    again = up(hosts, session="resume", args=("--resume", run.name))
    assert again.proc.wait(timeout=180) == 0, again.output()
    assert f"resuming run {run.name} at sample {len(before)}/11" in again.output()
    samples = journal.read(run / "samples.jsonl")
    assert [s["i"] for s in samples] == list(range(11)) and samples[:len(before)] == before  # none lost or repeated
    resumed = journal.load(run / "run.json")
    assert resumed["finished"] and resumed["launches"] == [info["launch"]] != [resumed["launch"]]
    # the rig was started afresh: zeroed before the new launch's first sample, and its samples have the drift
    # of its own zeros only
    new = [z for z in journal.read(run / "zeros.jsonl") if z["launch"] == resumed["launch"]]
    assert new and new[0]["before_sample"] == len(before)
    for s in samples[len(before):]:
        assert s["F_zero"] == pytest.approx(zero_taken_off(new, s))
    assert (run / "report.md").is_file() and (run / "recording-2.mcap").is_file()


def test_resume_refuses_a_finished_run_another_matrix_and_a_name_with_no_run(tmp_path):
    runs = tmp_path / "runs"
    (runs / "a").mkdir(parents=True)
    opt = object.__new__(Optimiser)  # _named_run needs only the params and the matrix
    opt.p, opt.matrix = {"matrix": "tiny.yaml"}, parse_matrix(yaml.safe_load(TINY))
    journal.dump(runs / "a" / "run.json", {"launch": "L1", "matrix": opt.matrix.source})
    assert opt._named_run("a", runs, "L2") == runs / "a"
    assert journal.load(runs / "a" / "run.json") == {"launch": "L2", "launches": ["L1"], "matrix": opt.matrix.source}
    assert opt._named_run(str(runs / "a"), runs, "L2") == runs / "a"  # a folder too; this launch's already
    with pytest.raises(ValueError, match="--resume b: no run there"):
        opt._named_run("b", runs, "L2")
    journal.dump(runs / "a" / "run.json", {"matrix": opt.matrix.source, "finished": "2026-12-24T12:00:00"})
    with pytest.raises(ValueError, match="--resume a: that run finished at 2026-12-24T12:00:00"):
        opt._named_run("a", runs, "L2")
    journal.dump(runs / "a" / "run.json", {"matrix": {"name": "other"}})
    with pytest.raises(ValueError, match="--resume a: that run's test matrix is not tiny.yaml's"):
        opt._named_run("a", runs, "L2")


@pytest.mark.parametrize("data, message", [
    ({"phases": []}, "phases must be a non-empty list"),
    ({"phases": [{"misalignment": {}}]}, "a baseline must come first"),
    ({"phases": [{"baseline": {"psi": [30]}}]}, r"phase 1: psi\[\] = 30"),
    ({"phases": [{"wandering": {"samples": 0}}]}, "phase 1: samples = 0"),
    ({"phases": [{"optimisation": {"CLt": 0.5}}]}, "phase 1: samples = None"),
    ({"phases": [{"optimisation": {"CLt": 0.5, "samples": 3, "sigma": 1}}]}, r"unknown keys \['sigma'\]"),
    ({"phases": [{"wander": {}}]}, "each phase is one of"),
    ({"phases": [{"baseline": {"psi": [0]}}], "average_s": 0}, "average_s = 0"),
    ({"phases": [{"baseline": {"psi": [0]}}], "zero": {"average_s": 5}}, "zero: must be a mapping with every"),
    ({"phases": [{"baseline": {"psi": [0]}}], "zero": {"every": 0}}, "zero: every = 0"),
    ({"phases": [{"baseline": {"psi": [0]}}], "zero": {"every": 5, "V": 0}}, "zero: must be a mapping"),
])
def test_matrix_errors_name_the_phase_and_key(data, message):
    with pytest.raises(MatrixError, match=message):
        parse_matrix(data)


def test_matrix_expands_a_sweep_and_counts_samples():
    m = parse_matrix({"phases": [{"baseline": {"psi": {"from": -18, "to": 10, "step": 2}}},
                                 {"misalignment": None}, {"wandering": {"samples": 5}},
                                 {"optimisation": {"CLt": 0.65, "samples": 3, "average_s": 9}}]})
    assert m.phases[0].psi[0] == -18 and m.phases[0].psi[-1] == 10 and len(m.phases[0].psi) == 15
    assert m.samples == 15 + 5 + 3 and m.phases[3].average_s == 9 and m.phases[2].average_s == 2.0
