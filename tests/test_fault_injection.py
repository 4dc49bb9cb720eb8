"""Fault injection (issue 8): during a short simulated experiment every process is killed (-9) in turn.

Each must be back within 2 s; the actuators' safe states must come within 150 ms of their command's
owner dying; the experiment must finish, with each sample of the test matrix measured once: the
design points of an undisturbed run, none lost and none repeated. Its own module: the whole rig."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest
import yaml

from dsim import Bus
from dsim.config import load
from dsim.recording import read_recording
from processes.optimiser.domain import Domain
from processes.optimiser.matrix import parse_matrix
from processes.optimiser.wander import wander
from tests.conftest import peer, wait_for
from tests.test_experiment import TINY, experiment
from tests.test_rig import TWINS

MATRIX = TINY.replace("wandering: {samples: 8,", "wandering: {samples: 12,")  # a sample or more after each kill
N_WANDER = 12

BACK_S = 2.0  # issue 8: a killed process back within 2 s
SAFE_NS = 150e6  # issue 8: the safe state within 150 ms of a command going stale
# who is killed, in this order, and what must then follow within SAFE_NS: (variable, its value's start)
KILLS = {
    "control": [("servos.safe", "control.theta_cmd silent")],
    "trainer": [],
    "cameras": [("control.status", "holding: vision.z silent")],
    "optimiser": [("table.safe", "opt.psi_ref silent")],
    "recorder": [],
    "turntable": [],
    "estop": [("servos.safe", "estop.active silent"), ("table.safe", "estop.active silent")],
    "vision": [("control.status", "holding: vision.z silent")],
    "servos": [],
    "balance": [],
    "tunnel": [],
    "windtunnel": [],
}


def _incarnation(bus: Bus, process: str) -> int | None:
    s = bus.read(f"{process}.health")
    return None if s is None else s.incarnation


def test_every_process_killed_in_turn_and_the_experiment_loses_and_repeats_no_sample(up, tmp_path):
    assert MATRIX != TINY
    runs = tmp_path / "runs"
    twins = TWINS.replace("processes.turntable, params: {", "processes.turntable, params: {estop_required: true, ")
    twins = twins.replace("servos: {module: processes.servos}",
                          "servos: {module: processes.servos, params: {estop_required: true}}")
    assert twins.count("estop_required") == 2
    u = up(experiment(tmp_path, MATRIX, twins, "stale_s: 0.1", extra="estop: {module: processes.estop}\n    "),
           session="faults")
    bus = Bus("faults", "injector", zenoh_settings=peer(load(u.hosts).hosts["localhost"].router),
              inputs=["*.health", "servos.safe", "table.safe", "control.status", "opt.iteration"]).open()
    back, seen, safe = {}, {}, {}
    try:
        wait_for(lambda: (bus.value("opt.iteration") or 0) >= 2, 60, interval=0.1,
                 what="the experiment under way\n" + u.output())
        for name, follows in KILLS.items():
            was = wait_for(lambda name=name: _incarnation(bus, name), 10, what=f"{name}'s health")
            done = bus.value("opt.iteration")
            marks = {var: bus.read(var) for var, _ in follows}
            pid = bus.peers()[name].meta["pid"]
            killed = time.time_ns()
            os.kill(pid, signal.SIGKILL)
            for var, start in follows:
                s = wait_for(lambda var=var, start=start: (s := bus.read(var)) is not None
                             and s.seq != marks[var].seq and s.value.startswith(start) and s, 5,
                             what=f"{var} after {name} was killed\n" + u.output())
                safe[f"{name}: {var}"] = (s.t_ns - killed) / 1e6
            wait_for(lambda name=name, was=was: _incarnation(bus, name) not in (None, was), 10, interval=0.01,
                     what=f"{name} back\n" + u.output())
            seen[name] = (time.time_ns() - killed) / 1e9
            # back: its first health (written when its setup is done), by its own clock; seen: here
            first = bus.peers()[name].meta["incarnation"]
            back[name] = (bus.read(f"{name}.health").t_ns - killed) / 1e9 if first else None
            wait_for(lambda done=done: bus.value("opt.iteration") > done, 60, interval=0.05,
                     what=f"a sample measured after {name} came back\n" + u.output())
        assert u.proc.wait(timeout=240) == 0, u.output()
    finally:
        bus.close()
    print(json.dumps({"back_s": back, "seen_s": seen, "safe_ms": safe}, indent=1))
    assert all(f"{name} killed by signal 9; restart 1/" in u.output() for name in KILLS)
    slow = {n: s for n, s in back.items() if s > BACK_S}
    assert not slow, f"back later than {BACK_S} s: {slow}"
    late = {k: ms for k, ms in safe.items() if ms > SAFE_NS / 1e6}
    assert not late, f"safe states later than {SAFE_NS / 1e6:.0f} ms: {late}"

    (run,) = [d for d in runs.iterdir() if d.is_dir()]
    samples = [json.loads(line) for line in (run / "samples.jsonl").read_text().splitlines()]
    n = 6 + N_WANDER + 2
    assert [s["i"] for s in samples] == list(range(n))  # none lost, none repeated
    assert [(s["phase"], s["phase_no"]) for s in samples] == (
        [("baseline", 0)] * 6 + [("wandering", 2)] * N_WANDER + [("optimisation", 3)] * 2)
    # the design points are those of an undisturbed run: the sweep's angles and the wandering's seeded inputs
    matrix = parse_matrix(yaml.safe_load(MATRIX))
    assert [s["psi_ref"] for s in samples[:6]] == list(matrix.phases[0].psi)
    eps = json.loads((run / "misalignment.json").read_text())["eps"]
    start = np.r_[matrix.phases[0].psi[-1] + eps, np.zeros(5)]
    domain = Domain()
    X = wander(domain, N_WANDER, 3, fraction=0.5, start=np.clip(start, domain.lo, domain.hi))
    assert np.array_equal([[s["alpha_cmd"], *s["u_cmd"]] for s in samples[6:6 + N_WANDER]], X)
    # the trainer learnt each of them once, whoever restarted meanwhile
    training = [json.loads(line) for line in (run / "training.jsonl").read_text().splitlines()]
    taught = sum(-6.0 <= s["psi"] + eps <= 8.0 for s in samples[:6]) + N_WANDER + 2
    assert training[-1]["trained_on"] == taught
    assert json.loads((run / "run.json").read_text())["finished"]
    assert "resuming run" in u.output() and (run / "report.md").is_file()
    # the recorder's two parts: the killed one readable up to its last chunk, the second one whole
    parts = sorted(run.glob("recording*.mcap"))
    assert [p.name for p in parts] == ["recording-2.mcap", "recording.mcap"]
    for p in parts:
        assert len(read_recording(str(p))["balance.F"]) > 100, p
    ids = {int(v[0]) for p in parts for _, v in read_recording(str(p)).get("opt.sample", [])}
    assert len(ids) == taught


@pytest.mark.parametrize("cut", [0, 1, 7])
def test_a_journal_line_cut_short_by_a_crash_is_dropped(tmp_path, cut):
    from dsim import journal

    path = tmp_path / "samples.jsonl"
    journal.append(path, {"i": 0})
    journal.append(path, {"i": 1})
    whole = path.read_bytes()
    path.write_bytes(whole + b'{"i": 2, "phase"'[:cut])
    assert journal.read(path) == [{"i": 0}, {"i": 1}]
    assert path.read_bytes() == whole  # cut back: the next record starts on a line of its own
    journal.append(path, {"i": 2})
    assert journal.read(path) == [{"i": 0}, {"i": 1}, {"i": 2}]
