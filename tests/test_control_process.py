"""The shape control process on the bus: refusals, holding on stale vision, limits, and the closed loop
through the servo, camera and vision processes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dsim import Bus, Var
from dsim.config import load
from tests.conftest import peer, wait_for


def _bus(u, session, name, outputs, inputs):
    router = load(u.hosts).hosts["localhost"].router
    return Bus(session, name, zenoh_settings=peer(router), inputs=inputs, outputs=outputs).open()


def _controller_alone(up, session: str) -> Bus:
    """The control process on its own, and a bus that plays the optimiser and vision to it."""
    u = up("control: {module: processes.control}\n", session=session)
    bus = _bus(u, session, "fake", [Var("opt.z_ref", shape=(12,), unit="mm"), Var("vision.z", shape=(12,), unit="mm"),
                                    Var("vision.valid", "bool", shape=(12,)), Var("servos.safe", "str")], ["control.*"])
    bus.write("servos.safe", "")  # servos that follow
    bus.end_step()
    return bus


def test_refuses_out_of_limit_references_and_holds_on_stale_vision(up):
    bus = _controller_alone(up, "ctltest")
    try:
        wait_for(lambda: bus.value("control.status") is not None, 30, what="the controller up")
        assert bus.value("control.status").startswith("holding: no vision")
        bus.write_many({"opt.z_ref": np.full(12, 3.0)})
        bus.end_step()
        wait_for(lambda: np.allclose(bus.value("control.z_ref"), 3.0), 10, what="the reference taken")
        bus.write("opt.z_ref", np.r_[np.full(11, 3.0), 12.0])  # beyond the TE limit
        bus.end_step()
        wait_for(lambda: "refused" in bus.value("control.status"), 10, what="the refusal")
        assert np.allclose(bus.value("control.z_ref"), 3.0)  # never reaches the servos
        # live vision, stuck at zero: the command moves but stays within the servo limits
        for _ in range(3):
            bus.write_many({"vision.z": np.zeros(12), "vision.valid": np.ones(12, bool)})
            bus.end_step()
            wait_for(lambda: bus.value("control.status").startswith("tracking"), 10, what="tracking")
        theta = bus.value("control.theta_cmd")
        assert np.all(np.abs(theta) <= 25.0)
        # vision stops: within stale_s the controller holds its last command and says why
        wait_for(lambda: "vision.z silent" in bus.value("control.status"), 10, what="holding on stale vision")
        held = bus.read("control.theta_cmd").seq
        steps0 = json.loads(wait_for(lambda: bus.value("control.health"), 10, what="the health"))["steps"]
        wait_for(lambda: json.loads(bus.value("control.health"))["steps"] > steps0 + 20, 10, what="20 more ticks")
        assert bus.read("control.theta_cmd").seq == held and "vision.z silent" in bus.value("control.status")
        assert bus.read("control.theta_cmd").silence < 0.1  # held, and still confirmed: the servos keep following
    finally:
        bus.close()


def test_holds_while_the_servos_are_in_their_safe_state(up):
    bus = _controller_alone(up, "ctlsafe")
    try:
        def feed(status: str) -> bool:
            bus.write_many({"vision.z": np.zeros(12), "vision.valid": np.ones(12, bool)})
            bus.end_step()
            return (bus.value("control.status") or "").startswith(status)
        bus.write("opt.z_ref", np.full(12, 3.0))
        wait_for(lambda: feed("tracking"), 30, what="tracking")
        bus.write("servos.safe", "e-stop pressed")
        wait_for(lambda: feed("holding: servos in their safe state (e-stop pressed)"), 10, what="holding")
        held = bus.read("control.theta_cmd").seq
        steps0 = json.loads(wait_for(lambda: bus.value("control.health"), 10, what="the health"))["steps"]
        wait_for(lambda: feed("holding") and json.loads(bus.value("control.health"))["steps"] > steps0 + 20, 10,
                 what="20 more ticks")
        assert bus.read("control.theta_cmd").seq == held  # no integration against servos that do not move
        bus.write("servos.safe", "")
        wait_for(lambda: feed("tracking"), 10, what="tracking again")
    finally:
        bus.close()


def test_settled_when_the_shape_is_at_the_reference(up):
    bus = _controller_alone(up, "ctlsettle")
    try:
        wait_for(lambda: bus.value("control.status") is not None, 30, what="the controller up")
        bus.write("opt.z_ref", np.full(12, 3.0))
        bus.end_step()
        wait_for(lambda: bus.value("control.z_ref") is not None and np.allclose(bus.value("control.z_ref"), 3.0),
                 10, what="the reference taken")

        def feed(z: float, settled: bool) -> bool:  # vision keeps coming (a bounded wait, not a sleep)
            bus.write_many({"vision.z": np.full(12, z), "vision.valid": np.ones(12, bool)})
            bus.end_step()
            return bus.value("control.settled") is settled
        assert bus.value("control.settled") is False  # a new reference is not settled yet
        wait_for(lambda: feed(3.0, True), 10, what="settled at the reference")
        # vision stuck 3 mm short: the controller pushes until every servo is at its limit, where it can do
        # no more: settled again, at the limits
        bus.write("opt.z_ref", np.full(12, 3.5))  # a new reference: unsettled again
        bus.end_step()
        wait_for(lambda: feed(0.0, False), 10, what="unsettled 3.5 mm away")
        wait_for(lambda: feed(0.0, True), 20, what="settled at the servo limits")
        assert np.allclose(np.abs(bus.value("control.theta_cmd")), 25.0)
    finally:
        bus.close()


@pytest.mark.parametrize("mode", ["adaptive"])
def test_the_closed_loop_reaches_the_reference_through_servos_cameras_and_vision(up, mode):
    u = up(f"""\
        servos: {{module: processes.servos}}
        cameras: {{module: processes.cameras}}
        vision: {{module: processes.vision}}
        control: {{module: processes.control, params: {{mode: {mode}}}}}
        """, session="looptest")
    bus = _bus(u, "looptest", "opt", [Var("opt.z_ref", shape=(12,), unit="mm")], ["vision.*", "control.*"])
    try:
        wait_for(lambda: bus.value("vision.z") is not None, 60, what="vision running")
        ref = np.linspace(-5.0, 5.0, 12)
        bus.write("opt.z_ref", ref)
        bus.end_step()
        wait_for(lambda: np.abs(bus.value("vision.z") - ref).max() < 0.5, 30, interval=0.05,
                 what="vision.z within 0.5 mm of z_ref")
        assert np.all(np.abs(bus.value("control.theta_cmd")) <= 25.0)
    finally:
        bus.close()
