"""The default session's job (the jig sweep), shortened, run on the whole simulated rig.

Its own module, so that it never overlaps the module-scoped rig of test_rig.py on a 2-core machine."""

from __future__ import annotations

import json

import pytest

from tests.test_rig import TWINS


def test_the_sweep_job_measures_a_jig_polar_through_the_rig(up):
    """The default session's job, shortened: lift grows with the table angle; the session ends with it."""
    u = up(TWINS.rstrip(" ") + """\
    sweep:
      module: processes.demo.sweep
      job: true
      params: {angles: [-4.0, 2.0], settle_s: 0.5, average_s: 1.0}
    """, session="sweeptest")
    assert u.proc.wait(timeout=90) == 0, u.output()
    line = next(x for x in u.output().splitlines() if "sweep: summary" in x)
    points = json.loads(line.split("sweep: summary ", 1)[1])["points"]
    assert [p["psi"] for p in points] == pytest.approx([-4.0, 2.0], abs=0.02)
    assert all(p["samples"] > 800 for p in points)  # 1 s of 1 kHz balance samples each
    # CL from the balance: jig lift slope ~0.1/deg at alpha = psi + 1.6
    assert 0.4 < points[1]["CL"] - points[0]["CL"] < 0.8
