"""The aerodynamic plant core: lifting line, section table, calibration, trim, reference optimum."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from processes.windtunnel.liftingline import RAD, LiftingLine
from processes.windtunnel.optimum import cma_es, slsqp
from processes.windtunnel.plant import JIG_ALPHA0_DEG, JIG_CD, JIG_CL, Plant, TrimError, skin_operator
from processes.windtunnel.sections import SectionTable, TableError
from tools.validate_plant import glauert_rectangular, linear_law

DATA = Path(__file__).with_name("data")


@pytest.fixture(scope="module")
def plant():
    return Plant()


def test_elliptic_wing_matches_the_analytic_solution():
    b, c0, alpha = 1.8, 0.4, 4.0
    ll = LiftingLine(b, lambda y: c0 * np.sqrt(1 - (y / b) ** 2), n=40, leak=1.0)
    CL, CDi = ll.coefficients(ll.solve(np.full(40, alpha), linear_law()))
    AR = (2 * b) ** 2 / (2 * ll.area)
    CLe = 2 * np.pi * alpha * RAD / (1 + 2 / AR)
    assert CL == pytest.approx(CLe, rel=0.015)
    assert CDi == pytest.approx(CLe**2 / (np.pi * AR), rel=0.015)


def test_rectangular_wing_matches_glauert_and_converges():
    errs = []
    CLg, CDg = glauert_rectangular(12.0, 5.0)
    for n in (10, 20, 40, 80):
        ll = LiftingLine(1.8, 0.3, n=n, leak=1.0)
        CL, CDi = ll.coefficients(ll.solve(np.full(n, 5.0), linear_law()))
        errs.append(abs(CL / CLg - 1) + abs(CDi / CDg - 1))
    assert errs[2] < 0.015
    assert errs[3] < errs[1] < errs[0]  # refining converges


def test_root_image_is_a_mirror():
    """A half wing with a sealed root (leak 1) is half of a free wing of twice the span, whose
    loading is symmetric about its middle."""
    law = linear_law()
    half = LiftingLine(1.8, 0.3, n=40, leak=1.0)
    full = LiftingLine(3.6, 0.3, n=80, leak=0.0)
    s_full = full.solve(np.full(80, 3.0), law)
    assert np.allclose(s_full.G, s_full.G[::-1], rtol=1e-9)
    assert half.coefficients(half.solve(np.full(40, 3.0), law))[0] == pytest.approx(
        full.coefficients(s_full)[0], rel=0.01)
    free = LiftingLine(1.8, 0.3, n=40, leak=0.0)  # a leaking root loses lift
    assert free.coefficients(free.solve(np.full(40, 3.0), law))[0] < 0.9 * full.coefficients(s_full)[0]


def test_table_interpolation_against_neuralfoil_points():
    table = SectionTable()
    for p in json.loads((DATA / "neuralfoil_points.json").read_text())["points"]:
        cl, cd, cm = (v[0] for v in table.section(p["alpha_deg"], p["z_over_c"], p["Re"]))
        assert cl == pytest.approx(p["cl"], abs=0.01), p
        assert cd == pytest.approx(p["cd"], rel=0.03), p
        assert cm == pytest.approx(p["cm"], abs=0.003), p


def test_table_reproduces_its_nodes_and_refuses_a_wrong_morph_start():
    table = SectionTable()
    i, j, k = 45, 14, 4
    cl, cd, _ = table.section(table.alpha[i], table.z[j], table.re[k])
    assert cl[0] == pytest.approx(table.raw["cl"][i, j, k]) and cd[0] == pytest.approx(table.raw["cd"][i, j, k])
    with pytest.raises(TableError, match="built for x_morph 0.65.*--x-morph 0.7"):
        SectionTable(x_morph=0.7)


def test_skin_passes_the_actuators_and_is_smooth():
    y_act = np.linspace(0.075, 1.725, 12)
    y = np.linspace(0, 1.8, 200)
    M = skin_operator(y_act, y)
    z = np.sin(y_act * 3)
    assert np.allclose(skin_operator(y_act, y_act) @ z, z)
    assert np.allclose(M.sum(axis=1), 1.0)  # a uniform displacement stays uniform
    assert np.max(np.abs(np.diff(M @ z, 2))) < 1e-3  # no kinks


def test_jig_polar_and_zero_lift_alpha(plant):
    zero = np.zeros(12)
    for cl, cd in zip(JIG_CL, JIG_CD):
        assert plant.trim(cl, zero).CD == pytest.approx(cd, rel=0.03)
    assert abs(plant.zero_lift_alpha() - JIG_ALPHA0_DEG) <= 0.4


def test_trim_is_the_evaluation_at_the_trimmed_alpha(plant):
    z = np.linspace(-6, 8, 12)
    r = plant.trim(0.6, z)
    assert r.CL == pytest.approx(0.6, abs=1e-8)
    again = plant.evaluate(r.alpha, z)
    assert again.CL == pytest.approx(0.6, abs=1e-8) and again.CD == pytest.approx(r.CD, rel=1e-8)
    assert again.lift == pytest.approx(again.CL * again.q * plant.ll.area)
    with pytest.raises(TrimError):
        plant.trim(3.0, z)


def test_camber_adds_lift_and_rho_scales_forces(plant):
    zero = np.zeros(12)
    assert plant.evaluate(0.0, np.full(12, 5.0)).CL > plant.evaluate(0.0, zero).CL + 0.1
    a, b = plant.evaluate(1.0, zero, 15.0, 1.2), plant.evaluate(1.0, zero, 15.0, 1.1)
    assert a.lift / b.lift == pytest.approx(1.2 / 1.1 * a.CL / b.CL)


@pytest.mark.parametrize("kw, words", [
    ({"chord": -0.3}, "chord = -0.3 must be > 0"),
    ({"preset": "nope"}, "preset 'nope' is unknown"),
    ({"root_leak": 1.5}, "root_leak = 1.5 must be in 0..1"),
    ({"stations": 5}, "stations = 5 must be an integer in 12..400"),
])
def test_bad_plant_parameters_are_named(kw, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        Plant(**kw)


def test_two_optimisers_agree_on_the_reference_optimum(plant):
    a = slsqp(plant, 0.8, starts=1)
    b = cma_es(plant, 0.8, popsize=12, max_generations=120)
    assert np.max(np.abs(a.z)) <= 10 + 1e-6 and np.max(np.abs(b.z)) <= 10 + 1e-6
    assert a.CD == pytest.approx(b.CD, rel=5e-3)
    assert a.CD < plant.trim(0.8, np.zeros(12)).CD  # morphing pays


def test_the_twins_solver_thread_gives_the_newest_conditions_solution_and_says_when_there_is_none(plant):
    from processes.windtunnel.liftingline import LiftingLineError
    from processes.windtunnel.sim import Solver
    from tests.conftest import wait_for

    z = np.linspace(-4.0, 6.0, 12)
    solver = Solver(Plant())
    try:
        for alpha in (1.0, 2.0, 3.0):  # asked faster than solved: the newest one is what it ends on
            solver.ask(alpha, z, 15.0, 1.225)
        expected = plant.evaluate(3.0, z)
        wait_for(lambda: solver.result is not None and solver.result[0] == pytest.approx(expected.CL, abs=1e-9),
                 5, what="the solution at alpha 3")
        assert solver.result == pytest.approx([expected.CL, expected.CD, expected.Cm], abs=1e-9)
        assert solver.error == ""
    finally:
        solver.close()

    class Folded:  # a plant with no solution at this condition (a fold past stall)
        def evaluate(self, *condition):
            raise LiftingLineError("Newton stalled")

    solver = Solver(Folded())
    try:
        solver.ask(18.0, z, 15.0, 1.225)
        wait_for(lambda: solver.error, 5, what="the solver's error")
        assert solver.error.startswith("no aerodynamics at alpha 18.00 deg") and solver.result is None
    finally:
        solver.close()
