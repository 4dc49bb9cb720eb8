"""Safe states (issue 8): a command that falls silent, the e-stop, and a lost e-stop bring the servos to
hold and the turntable to a stop within 150 ms; the command back, they follow again."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from dsim import Bus, Var, VarError
from dsim.config import load
from processes.estop import PROCESS as EStop
from tests.conftest import Values, confirmed, peer, wait_for

LIMIT_NS = 150e6  # issue 8: the safe state within 150 ms of the last command


def test_a_confirmed_value_keeps_its_seq_and_restarts_the_readers_silence(make_bus):
    owner = make_bus("owner", outputs=[Var("a.cmd"), Var("a.log", kind="stream")])
    reader = make_bus("reader", inputs=["a.*"])
    owner.write("a.cmd", 1.5)
    owner.end_step()
    first = wait_for(lambda: reader.read("a.cmd"), 10, what="a.cmd at the reader")
    wait_for(lambda: reader.read("a.cmd").silence > 0.05, 5, what="a.cmd silent 50 ms")
    owner.confirm(["a.cmd"])
    owner.end_step()
    again = wait_for(lambda: (s := reader.read("a.cmd")).silence < 0.05 and s, 5, what="the confirmation")
    assert (again.value, again.seq, again.t_ns) == (first.value, first.seq, first.t_ns)
    assert reader.wait("a.cmd", newer_than=first.seq, timeout=0.05) is None  # no new value for waiters
    owner.confirm(["a.cmd"], older_than=10.0)  # sent within 10 s: nothing to confirm, no frame
    frames = owner.tx_frames
    owner.end_step()
    assert owner.tx_frames == frames
    owner.write("a.log", 1.0)
    with pytest.raises(VarError, match="a.log is a stream: only state variables are confirmed"):
        owner.confirm(["a.log"])


def _rig(up, processes: str, session: str):
    """`dsim up` of `processes` (YAML), and a bus `opt` that commands both actuators on its router."""
    u = up(processes, session=session)
    bus = Bus(session, "opt", zenoh_settings=peer(load(u.hosts).hosts["localhost"].router),
              outputs=[Var("control.theta_cmd", shape=(12,), unit="deg"), Var("opt.psi_ref", unit="deg")],
              inputs=("servos.*", "table.*", "estop.*", "*.health")).open()
    return u, bus


ACTUATORS = "servos: {module: processes.servos}\nturntable: {module: processes.turntable}\n"
COMMANDS = ("control.theta_cmd", "opt.psi_ref")


def _following(bus: Bus) -> bool:
    """Both actuators follow their commands (the commands confirmed meanwhile)."""
    return confirmed(bus, *COMMANDS) and bus.value("servos.safe") == "" and bus.value("table.safe") == ""


def test_silent_commands_hold_the_servos_and_stop_the_table_within_150_ms(up):
    u, bus = _rig(up, ACTUATORS, "safesilent")
    try:
        bus.write_many({"control.theta_cmd": np.full(12, -25.0), "opt.psi_ref": 0.0})
        wait_for(lambda: _following(bus) and np.allclose(bus.value("servos.theta"), -25.0, atol=0.01), 30,
                 what="the servos at -25°")
        assert bus.value("servos.safe") == "" and bus.value("table.safe") == ""
        # a 50° servo move (170 ms at the servos' slew) and a 10° table move (1 s), then silence
        bus.write_many({"control.theta_cmd": np.full(12, 25.0), "opt.psi_ref": 10.0})
        bus.end_step()
        sent = time.time_ns()
        for var, owner in (("servos.safe", "servos"), ("table.safe", "turntable")):
            s = wait_for(lambda var=var: (s := bus.read(var)) is not None and s.value and s, 5, what=f"{var}")
            assert s.value.startswith(f"{'control.theta_cmd' if owner == 'servos' else 'opt.psi_ref'} silent for over 100 ms")
            assert s.t_ns - sent <= LIMIT_NS, f"{owner} took {(s.t_ns - sent) / 1e6:.0f} ms to its safe state"
            wait_for(lambda owner=owner, var=var: (h := json.loads(bus.value(f"{owner}.health") or "{}"))
                     .get("state") == "safe" and h["last_error"] == bus.value(var), 5, what=f"{owner}'s health")
        # held where they were: the servos settle partway through their move (the hold reaches them a
        # command delay late, so they overshoot it and come back), the table partway through its ramp
        def still():
            theta = bus.read("servos.theta")
            later = wait_for(lambda: (s := bus.read("servos.theta")).seq >= theta.seq + 20 and s, 5, what="20 ticks")
            return np.allclose(later.value, theta.value, atol=0.01) and later
        held = wait_for(still, 5, what="the servos holding still")
        assert np.all(held.value < 20.0) and np.all(held.value > -20.0)
        target = bus.value("table.target")
        assert 0.0 < target < 2.0 and abs(wait_for(lambda: bus.read("table.psi"), 5).value - target) < 0.5
        # the commands back: both follow again
        wait_for(lambda: _following(bus) and bus.value("table.target") == 10.0
                 and np.allclose(bus.value("servos.theta"), 25.0, atol=0.01), 10, what="following again")
    finally:
        bus.close()


def test_the_e_stop_and_a_lost_e_stop_bring_every_actuator_to_its_safe_state(up):
    u, bus = _rig(up, ACTUATORS + "estop: {module: processes.estop}\n", "safeestop")
    try:
        bus.write_many({"control.theta_cmd": np.zeros(12), "opt.psi_ref": 0.0})
        wait_for(lambda: _following(bus) and bus.value("estop.active") is False, 30, what="the rig up")
        pressed = time.time_ns()
        assert bus.request_set("estop", "estop.active", True)["ok"]
        for var in ("servos.safe", "table.safe"):
            s = wait_for(lambda var=var: confirmed(bus, *COMMANDS) and (s := bus.read(var)).value and s, 5, what=var)
            assert s.value == "e-stop pressed" and s.t_ns - pressed <= LIMIT_NS
        n = bus.read("servos.theta").seq
        wait_for(lambda: confirmed(bus, *COMMANDS) and bus.read("servos.theta").seq > n + 60, 5, what="0.3 s more")
        assert bus.value("servos.safe") == bus.value("table.safe") == "e-stop pressed"  # latched, commands or not
        bus.request_set("estop", "estop.active", False)
        wait_for(lambda: _following(bus), 5, what="released")
        # the e-stop process killed: its silence stops the rig; the launcher brings it back, released
        pid = bus.peers()["estop"].meta["pid"]
        os.kill(pid, signal.SIGKILL)
        killed = time.time_ns()
        s = wait_for(lambda: confirmed(bus, *COMMANDS) and (s := bus.read("table.safe")).value and s, 5,
                     what="the lost e-stop")
        assert s.value.startswith("estop.active silent for over 100 ms") and s.t_ns - killed <= LIMIT_NS
        wait_for(lambda: _following(bus), 10, what="the e-stop back")
        assert "restart 1/" in u.output()
    finally:
        bus.close()


def test_a_pressed_e_stop_stays_pressed_across_a_restart(tmp_path):
    latch = tmp_path / "estop.json"
    bus = Values()
    first = EStop("estop", bus, params={"latch_file": str(latch)})
    first.setup()
    assert bus["estop.active"] is False and json.loads(latch.read_text()) == {"active": False}
    bus["estop.active"] = True  # as `dsim set estop.active true` writes it
    first.step()
    assert json.loads(latch.read_text()) == {"active": True}
    restarted = Values()
    EStop("estop", restarted, params={"latch_file": str(latch)}).setup()
    assert restarted["estop.active"] is True
    latch.write_text("{not json")
    broken = Values()
    proc = EStop("estop", broken, params={"latch_file": str(latch)})
    proc.setup()
    assert broken["estop.active"] is True and "e-stop pressed" in proc.last_error
