"""A mixed host (issue 7): the servos process on its real `dynamixel` driver, against an emulated servo bus on a
pseudo-terminal, in a session launched by `dsim up`; commands go through, a servo that falls silent puts the
process in its visible fault state, and it recovers when the servo answers again."""

from __future__ import annotations

import json

import numpy as np

from dsim.bus import Bus
from dsim.config import load
from dsim.spec import Var
from tests.conftest import confirmed, peer, wait_for
from tests.emulators.dynamixel import DynamixelBus

IDS = list(range(21, 33))


def test_real_servo_driver_in_a_launched_host_commands_faults_and_recovers(up):
    with DynamixelBus(IDS) as servos:
        u = up(f"""\
        servos:
          module: processes.servos
          driver: dynamixel
          rate: 100
          params: {{dynamixel_port: {servos.port}, dynamixel_ids: {IDS}, dynamixel_timeout_s: 0.05}}
        """, session="mixed")
        router = load(u.hosts).hosts["localhost"].router
        bus = Bus("mixed", "tester", zenoh_settings=peer(router), inputs=["servos.*"],
                  outputs=[Var("control.theta_cmd", shape=(12,), unit="deg")]).open()
        try:
            health = lambda: json.loads(bus.value("servos.health", "{}"))  # noqa: E731
            wait_for(lambda: health().get("state") == "safe" and health()["last_error"] == "no control.theta_cmd yet"
                     and bus.read("servos.theta") is not None, 30,
                     what="the servos process holding on the emulated bus\n" + u.output())
            cmd = np.r_[np.linspace(-20, 20, 11), 60.0]  # the last far past the ±25° limit
            bus.write("control.theta_cmd", cmd)
            wait_for(lambda: confirmed(bus, "control.theta_cmd")
                     and np.allclose(bus.value("servos.theta"), np.r_[cmd[:11], 25.0], atol=0.1), 10,
                     what="servos.theta at the command, the last held to 25°")
            assert servos.position(IDS[-1]) == 2048 + round(25 * 4096 / 360)  # the limit held at the device
            servos.silent = {IDS[6]}
            wait_for(lambda: confirmed(bus, "control.theta_cmd") and health().get("state") == "fault", 10,
                     what="the fault state")
            assert f"servo {IDS[6]} did not answer" in health()["last_error"]
            ls = u.dsim("ls")
            assert ls.returncode == 0 and "fault" in ls.stdout and f"servo {IDS[6]}" in ls.stdout
            servos.silent = set()
            wait_for(lambda: confirmed(bus, "control.theta_cmd") and health().get("state") == "running", 10,
                     what="recovery when the servo answers again")
            assert "truth.z" not in bus.names()  # only the sim driver knows the ground truth
        finally:
            bus.close()


def test_a_launched_real_driver_without_its_bus_fails_by_name(up):
    u = up("""\
    servos:
      module: processes.servos
      driver: dynamixel
      restart: {max: 0}
      params: {dynamixel_port: /dev/nonexistent-rs485, dynamixel_timeout_s: 0.05}
    """, session="nobus")
    assert u.proc.wait(timeout=30) != 0
    out = u.output()
    assert "/dev/nonexistent-rs485" in out and "gave up after 0 restarts" in out


def test_a_mixed_host_of_real_drivers_on_emulators_and_simulated_rest_runs(up):
    from tests.emulators.balance import StreamingBalance
    from tests.emulators.turntable import TableDrive
    from tests.test_balance_stream import udp_port

    port = udp_port()
    with DynamixelBus(IDS) as servos, TableDrive(psi0=1.0) as table, StreamingBalance(("127.0.0.1", port)) as bal:
        bal.raw = [0.05, 0.4, 0.0, 0, 0, 0]
        u = up(f"""\
        tunnel: {{module: processes.tunnel}}
        balance:
          module: processes.balance
          driver: stream
          params: {{stream_source: "udp://127.0.0.1:{port}"}}
        turntable:
          module: processes.turntable
          driver: rs232
          params: {{table_port: {table.port}, table_timeout_s: 0.05}}
        servos:
          module: processes.servos
          driver: dynamixel
          rate: 100
          params: {{dynamixel_port: {servos.port}, dynamixel_ids: {IDS}, dynamixel_timeout_s: 0.05}}
        control: {{module: processes.control}}
        """, session="mixedrig")
        router = load(u.hosts).hosts["localhost"].router
        names = ["tunnel", "balance", "turntable", "servos", "control"]
        bus = Bus("mixedrig", "tester", zenoh_settings=peer(router), inputs=["*"]).open()
        try:
            def healthy() -> bool:
                hs = [json.loads(bus.value(f"{n}.health", "{}")) for n in names]
                # nothing commands the table here: it holds in its safe state, and says why
                return (all(h.get("state") == ("safe" if n == "turntable" else "running") and h.get("steps", 0) > 20
                            for n, h in zip(names, hs)) and hs[names.index("turntable")]["last_error"]
                        == "no opt.psi_ref yet")

            wait_for(healthy, 30, interval=0.1, what="every process running and stepping\n" + u.output())
            assert bus.value("table.psi") == 1.0 and bus.value("tunnel.V") > 10  # the drive's encoder, the twin
            assert np.allclose(bus.value("balance.F"), [5.0, 40.0, 0.0], atol=1e-4)  # the calibration of the stream
            assert np.allclose(bus.value("servos.theta"), 0.0, atol=0.1)
            assert "truth.z" not in bus.names() and "truth.alpha" not in bus.names()
        finally:
            bus.close()
