"""The turntable twin (processes/turntable): PID tracking, encoder, hidden misalignment, limits, and the bus."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from dsim import Var
from processes.turntable import PROCESS as Turntable
from processes.turntable.pid import PID
from processes.turntable.table import Reference, quantise
from tests.conftest import Values, confirmed, wait_for
from tests.test_servos import alone_on_the_bus

P = Turntable.params
DT = 1 / Turntable.rate
COUNT = P["encoder_count_deg"]


def table(**params) -> tuple[Turntable, Values]:
    bus = Values()
    proc = Turntable("turntable", bus, params=params)
    proc.setup()
    return proc, bus


def run(proc: Turntable, bus: Values, psi_ref, seconds: float) -> dict[str, np.ndarray]:
    """Set opt.psi_ref and run the real process code for `seconds`; returns what it wrote, tick by tick."""
    bus["opt.psi_ref"] = psi_ref
    out = {name: [] for name in ("table.psi", "table.rate", "table.cmd", "truth.alpha")}
    for _ in range(round(seconds / DT)):
        proc.step()
        for name, values in out.items():
            values.append(bus[name])
    return {name: np.array(v) for name, v in out.items()}


@pytest.mark.parametrize("psi0, psi_ref", [(0.0, 0.5), (0.0, 10.0), (10.0, -18.0)])
def test_a_step_settles_to_one_encoder_count_without_overshoot(psi0, psi_ref):
    proc, bus = table(psi0_deg=psi0)
    ramp = abs(psi_ref - psi0) / P["psi_rate_max_dps"]
    out = run(proc, bus, psi_ref, ramp + 2.0)
    psi = out["table.psi"]
    overshoot = np.max(np.sign(psi_ref - psi0) * (psi - psi_ref))
    assert overshoot <= 1.01 * COUNT
    off = np.nonzero(np.abs(psi - psi_ref) > 1.01 * COUNT)[0]
    assert (off[-1] + 1) * DT < ramp + 1.0  # settled within a second of the end of the reference ramp
    assert np.abs(out["table.rate"]).max() < 1.1 * P["psi_rate_max_dps"]  # no faster than the reference
    assert np.abs(out["table.cmd"]).max() < 0.2  # smooth: far from the torque limit


def test_the_encoder_reads_whole_counts():
    assert quantise(0.0004, 0.001) == 0.0 and quantise(0.0006, 0.001) == 0.001 and quantise(-0.0016, 0.001) == -0.002
    proc, bus = table(encoder_count_deg=0.01)
    out = run(proc, bus, 3.0, 0.5)
    counts = out["table.psi"] / 0.01
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    true_psi = out["truth.alpha"] - P["eps_true_deg"]
    assert np.abs(out["table.psi"] - true_psi).max() <= 0.005 + 1e-12  # half a count
    assert len(np.unique(out["table.psi"])) < len(np.unique(true_psi))


def test_the_misalignment_shows_only_in_truth_alpha():
    runs = {}
    for eps in (0.0, P["eps_true_deg"], -3.0):
        proc, bus = table(eps_true_deg=eps)
        runs[eps] = run(proc, bus, 4.0, 1.5)
    base = runs[0.0]
    for eps, out in runs.items():
        assert np.array_equal(out["table.psi"], base["table.psi"])  # the rig cannot see eps...
        assert np.allclose(out["truth.alpha"] - base["truth.alpha"], eps)  # ...the aerodynamics do
    assert abs(runs[P["eps_true_deg"]]["truth.alpha"][-1] - (4.0 + P["eps_true_deg"])) < 2 * COUNT


def test_limits_hold_for_out_of_range_and_nan_references():
    proc, bus = table()
    rest = run(proc, bus, None, 0.2)["table.psi"]  # no reference yet: stay where the table is
    assert np.all(rest == 0.0)
    high = run(proc, bus, 1e9, 3.0)["table.psi"]
    assert high.max() <= P["psi_max_deg"] + COUNT and high[-1] == pytest.approx(P["psi_max_deg"], abs=1.01 * COUNT)
    held = run(proc, bus, math.nan, 1.0)["table.psi"]
    assert np.abs(held - P["psi_max_deg"]).max() <= 1.01 * COUNT  # NaN keeps the last valid reference
    low = run(proc, bus, -math.inf, 5.0)
    assert low["table.psi"].min() >= P["psi_min_deg"] - COUNT
    assert np.abs(low["table.rate"]).max() < 1.1 * P["psi_rate_max_dps"]


def test_the_reference_is_clamped_and_slewed():
    ref = Reference(0.0, psi_min=-20.0, psi_max=20.0, rate_max=10.0)
    assert [ref.step(100.0, 0.1) for _ in range(3)] == pytest.approx([1.0, 2.0, 3.0])
    ref.value = 19.5
    assert ref.step(None, 0.1) == 20.0 and ref.step(math.nan, 0.1) == 20.0
    assert ref.step(-math.inf, 0.1) == pytest.approx(19.0)
    outside = Reference(25.0, psi_min=-20.0, psi_max=20.0, rate_max=10.0)  # a table powered up out of range
    assert [outside.step(None, 0.1) for _ in range(2)] == pytest.approx([24.0, 23.0])


def test_pid_anti_windup():
    pid = PID(kp=0.001, ki=1.0, kd=0.0)
    pid.start(0.0, 0.0)
    u = [pid.update(100.0, 0.0, DT) for _ in range(2000)]  # 10 s far from a reference it cannot reach
    assert u[-1] == 1.0 and pid.integral <= 1.0 - 0.001 * 100.0 + 1e-12  # held where the output saturates
    back = [pid.update(-1.0, 0.0, DT) for _ in range(200)]  # the error reverses
    assert back[0] < 1.0 and back[-1] < 0.0  # off the limit at once, through zero within a second
    free = PID(kp=0.001, ki=1.0, kd=0.0, u_max=math.inf)
    for _ in range(2000):
        free.update(100.0, 0.0, DT)
    assert free.integral > 900  # what it would have to unwind without the anti-windup: 900 s at this error


def test_pid_derivative_on_measurement_and_bumpless_start():
    pid = PID(kp=0.0, ki=0.0, kd=1.0, u_min=-100.0, u_max=100.0)
    pid.start(0.0, 0.0)
    assert pid.update(10.0, 0.0, DT) == 0.0  # a reference step kicks nothing
    assert pid.update(10.0, 0.01, DT) == pytest.approx(-0.01 / DT)  # the measurement moving does
    pid = PID(kp=0.47, ki=2.36, kd=0.0244, beta=0.0)
    pid.start(5.0, 5.0, u=0.25)
    assert pid.update(5.0, 5.0, DT) == pytest.approx(0.25)


@pytest.mark.parametrize("key, value, words", [
    ("friction_Nms", 0.0, "friction_Nms = 0.0 must be > 0"),
    ("encoder_count_deg", -0.001, "encoder_count_deg = -0.001 must be > 0"),
    ("ki", -1.0, "ki = -1.0 must be >= 0"),
    ("beta", 2.0, "beta = 2.0 must be in [0, 1]"),
    ("psi_min_deg", 30.0, "psi_min_deg = 30.0 must be < psi_max_deg = 20.0"),
    ("eps_true_deg", math.nan, "eps_true_deg = nan must be finite"),
])
def test_bad_parameters_are_named(key, value, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        Turntable.check_params({**P, key: value})


def test_truth_is_declared_for_the_sim_driver_only():
    Turntable.check_truth()
    names = [v.name for v in Turntable.variables("turntable", P, "sim")]
    assert names == ["table.psi", "table.rate", "table.cmd", "table.target", "table.settled", "table.safe", "truth.alpha",
                     "turntable.health"]


def test_the_process_follows_psi_ref_on_the_bus(up):
    with alone_on_the_bus(up, "turntable", "opt", [Var("opt.psi_ref", unit="deg")], ("table.*", "truth.alpha")) as bus:
        bus.write("opt.psi_ref", 3.0)
        bus.end_step()
        # a 3° ramp at 10°/s and the settling: well under a second on the table's clock
        wait_for(lambda: confirmed(bus, "opt.psi_ref") and (s := bus.read("table.psi")) is not None
                 and abs(s.value - 3.0) <= 1.01 * COUNT, 10, what="table.psi at the reference")
        alpha = wait_for(lambda: bus.read("truth.alpha"), 5, what="truth.alpha").value
        assert alpha == pytest.approx(3.0 + P["eps_true_deg"], abs=2 * COUNT)
        assert abs(bus.read("table.cmd").value) < 0.2 and abs(bus.read("table.rate").value) < 1.0


def test_settled_only_at_the_target_and_still():
    from processes.turntable.table import Reference, Settled

    ref = Reference(0.0, psi_min=-20.0, psi_max=20.0, rate_max=10.0)
    s = Settled(tol=0.05, rate_tol=0.1, hold_s=0.25)
    dt = 0.005
    ref.step(2.0, dt)
    assert not s.update(ref, 0.0, 0.0, dt)  # the ramp is not done
    while ref.value != ref.target:
        ref.step(2.0, dt)
    assert not any(s.update(ref, 2.0, 0.0, dt) for _ in range(49))  # not yet held 0.25 s
    assert s.update(ref, 2.0, 0.0, dt)
    assert not s.update(ref, 2.0, 0.6, dt)  # moving again
    assert not s.update(ref, 2.07, 0.0, dt)  # off by more than the tolerance
    # at rest the encoder flicks by a count, its filtered rate ~0.1°/s: still settled, held from the first
    flicks = [s.update(ref, 2.0 + 0.001 * (k % 2), 0.1 * (-1) ** k, dt) for k in range(60)]
    assert not any(flicks[:49]) and all(flicks[50:])
    # but a creep of 0.2°/s within the tolerance is not settled
    s.update(ref, 2.07, 0.0, dt)
    assert not any(s.update(ref, 2.0 + 0.2 * k * dt, 0.2, dt) for k in range(60))
