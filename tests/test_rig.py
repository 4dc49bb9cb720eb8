"""The simulated rig: every twin runs as a process under `dsim up`; variables flow with the declared
shapes, units and rates, and the physical chain (table -> angle -> forces -> balance) holds together."""

from __future__ import annotations

import time

import numpy as np
import pytest

from dsim import Bus, Var
from dsim.cli import metas
from dsim.config import load
from tests.conftest import Up, commanding, peer, wait_for, write_hosts

TWINS = """\
    tunnel: {module: processes.tunnel}
    windtunnel: {module: processes.windtunnel, params: {unsteady: 0.001}}
    balance: {module: processes.balance, params: {slow: [0.0, 0.05, 0.0], drift_per_s: [0.0, 0.0, 0.0]}}
    turntable: {module: processes.turntable, params: {psi_rate_max_dps: 20.0}}
    servos: {module: processes.servos}
    cameras: {module: processes.cameras}
    """

# the interface table (DESIGN §3): variable -> (owner, shape, unit, updates per second)
ICD = {
    "tunnel.V": ("tunnel", (), "m/s", 10), "tunnel.rho": ("tunnel", (), "kg/m^3", 10),
    "truth.CL": ("windtunnel", (), "", 100), "truth.lift": ("windtunnel", (), "N", 100),
    "truth.drag": ("windtunnel", (), "N", 100),
    "balance.F": ("balance", (3,), "N, N, N m", 1000),  # samples, in blocks
    "table.psi": ("turntable", (), "deg", 200), "truth.alpha": ("turntable", (), "deg", 200),
    "servos.theta": ("servos", (12,), "deg", 200), "truth.z": ("servos", (12,), "mm", 200),
    "cameras.centroids": ("cameras", (5, 15, 2), "px", 250),
}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    u = Up(write_hosts(tmp_path_factory.mktemp("rig") / "hosts.yaml", TWINS, "rigtest"))
    router = load(u.hosts).hosts["localhost"].router
    # the test plays optimiser and controller; as a test it may look at the truth
    bus = Bus("rigtest", "tester", zenoh_settings=peer(router), inputs=["*"],
              outputs=[Var("opt.psi_ref", unit="deg"), Var("control.theta_cmd", shape=(12,), unit="deg")]).open()
    try:
        wait_for(lambda: all(bus.read(n) is not None for n in ICD), 60, interval=0.1, what="every twin's output")
        with commanding(bus, "opt.psi_ref", "control.theta_cmd"):  # as the optimiser's and controller's runtimes
            yield u, bus
    finally:
        bus.close()
        u.stop()


def test_the_twins_flow_with_declared_shapes_units_and_rates(rig):
    u, bus = rig
    found = metas(bus)
    for name, (owner, shape, unit, hz) in ICD.items():
        spec = {v["name"]: v for v in found[owner]["variables"]}[name]
        assert tuple(spec["shape"]) == shape and spec["unit"] == unit, (name, spec)
        assert bus.read(name).value.shape == shape if shape else np.isscalar(bus.read(name).value)
    # truth only where the driver is sim
    for process, meta in found.items():
        if any(p.startswith("truth.") for p in meta["inputs"]):
            assert meta["driver"] == "sim", process
    assert "eps_true_deg" not in found["turntable"]["parameters"]

    streams = ("balance.F", "cameras.centroids")
    for s in streams:
        bus.take(s)
    seq0 = {n: bus.read(n).seq for n in ICD}
    t0 = time.monotonic()
    wait_for(lambda: time.monotonic() - t0 > 3.0, 10, interval=0.05, what="a 3 s window")
    dt = time.monotonic() - t0
    for name, (_, _, _, hz) in ICD.items():
        n = len(bus.take(name)) if name in streams else bus.read(name).seq - seq0[name]
        # state updates may coalesce in a frame; every stream sample arrives
        assert 0.8 * hz < n / dt < 1.1 * hz, (name, n / dt, hz)


def test_the_physical_chain_table_angle_forces_balance(rig):
    u, bus = rig
    bus.write("opt.psi_ref", 4.0)
    bus.end_step()
    wait_for(lambda: abs(bus.value("table.psi") - 4.0) < 0.01, 20, what="the table at 4 deg")
    assert bus.value("truth.alpha") - bus.value("table.psi") == pytest.approx(1.6, abs=0.01)  # eps_true
    wait_for(lambda: bus.value("truth.CL") > 0.9, 10, what="the lift of alpha 5.6 deg")
    lift_flat = bus.value("truth.lift")

    bus.write("control.theta_cmd", np.full(12, 10.0))  # TE down: more camber, more lift
    bus.end_step()
    wait_for(lambda: np.all(bus.value("truth.z") > 3.0), 10, what="the trailing edge down")
    wait_for(lambda: bus.value("truth.lift") > lift_flat * 1.2, 10, what="more lift from camber")
    wait_for(lambda: settled(bus, "truth.lift"), 10, interval=0.0, what="the flow settled")
    # the balance sees the true forces (Fy = L cos a + D sin a) through its noise, in the same window
    bus.take("balance.F")
    F, truth = [], []

    def collect():
        F.extend(s.value for s in bus.take("balance.F"))
        lift, drag, a = bus.value("truth.lift"), bus.value("truth.drag"), np.radians(bus.value("truth.alpha"))
        truth.append(lift * np.cos(a) + drag * np.sin(a))
        return len(F) >= 2000

    wait_for(collect, 10, interval=0.02, what="2 s of samples")
    assert np.mean([f[1] for f in F]) == pytest.approx(np.mean(truth), abs=0.6)


def settled(bus, name, window=0.5, tol=0.02) -> bool:
    """Has `name` stayed within a fraction tol of its value for `window` seconds? (bounded by the
    caller's wait_for)"""
    v0, t0 = bus.value(name), time.monotonic()
    while time.monotonic() - t0 < window:
        if abs(bus.value(name) - v0) > tol * abs(v0):
            return False
        time.sleep(0.02)
    return True
