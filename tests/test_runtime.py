"""The process runtime: the rate loop, health, and a crash reported before the process goes."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from dsim import Var
from dsim.rate import RateLoop, p50_p99
from tests.conftest import ROOT, wait_for, write_hosts


def test_rate_loop_is_drift_free_and_counts_overruns():
    loop = RateLoop(200.0)
    deadlines = [loop.wait() for _ in range(40)]
    assert deadlines[-1] - deadlines[0] == pytest.approx(39 / 200.0, abs=1e-9)  # on the grid, no drift
    start = time.perf_counter()
    assert loop.wait() >= start - loop.period
    time.sleep(0.05)  # a step that takes 10 periods
    loop.step_done()
    loop.wait()
    assert loop.overruns >= 1 and loop.skipped >= 8  # missed ticks are skipped, not replayed in a burst
    stats = loop.stats()
    assert stats["rate_hz"] > 0 and stats["late_p99_us"] >= stats["late_p50_us"] >= 0


@pytest.mark.parametrize("n", [1, 2, 3, 4, 100, 101, 4096])
def test_health_percentiles_are_numpys_nearest_rank(n):
    a = np.random.default_rng(n).normal(size=n)
    assert p50_p99(a) == tuple(np.percentile(a, [50, 99], method="nearest"))


def test_bad_rate():
    with pytest.raises(ValueError, match="rate must be > 0 Hz"):
        RateLoop(0)


def test_health_reports_rate_and_a_crash_with_its_cause(make_bus, router, session_name, tmp_path):
    hosts = write_hosts(tmp_path / "hosts.yaml", """\
        tunnel:
          module: processes.tunnel
        crasher:
          module: tests.procs.crasher
          params: {wait_for: watcher.go}
        """, session=session_name, port=int(router.rsplit(":", 1)[1]))
    watcher = make_bus("watcher", inputs=["tunnel.health", "crasher.health"], outputs=[Var("watcher.go", "bool")])
    procs = [subprocess.Popen([sys.executable, "-m", "dsim.run", str(hosts), name], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for name in ("tunnel", "crasher")]
    try:
        def crashed():
            s = watcher.read("crasher.health")
            return s is not None and json.loads(s.value)["state"] == "fault" and json.loads(s.value)

        wait_for(lambda: watcher.read("crasher.health") is not None, 20, what="the crasher running")
        watcher.write("watcher.go", True)  # now that the watcher hears it: crash
        watcher.end_step()
        h = wait_for(crashed, 15, what="the crasher's last health")
        assert "RuntimeError: deliberate crash for the test" in h["last_error"]
        assert procs[1].wait(timeout=10) == 1
        tunnel = wait_for(lambda: (s := watcher.read("tunnel.health")) is not None
                          and json.loads(s.value)["rate_hz"] > 0 and json.loads(s.value), 10, what="tunnel health")
        assert tunnel["state"] == "running" and 8 < tunnel["rate_hz"] < 12 and tunnel["target_hz"] == 10
        # what setup made is frozen out of the collector's walks; its pauses are counted
        assert tunnel["gc_frozen"] > 10_000 and tunnel["gc_collections"] >= 0 and tunnel["gc_pause_max_ms"] >= 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
            p.wait(timeout=10)
