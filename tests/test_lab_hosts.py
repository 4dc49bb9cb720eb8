"""hosts.lab.yaml (issue 7): the three-PC lab deployment is valid, every device is on its real driver, the hosts'
zenoh endpoints join up, and every input has an owner somewhere. Nothing here contacts those addresses."""

from __future__ import annotations

import fnmatch
from pathlib import Path

import pytest

from dsim.bus import zenoh_config
from dsim.config import load

LAB = Path(__file__).resolve().parents[1] / "hosts.lab.yaml"
DEVICES = {"tunnel": "pitot", "balance": "stream", "turntable": "rs232", "servos": "dynamixel", "vision": "opencv"}


@pytest.fixture(scope="module")
def lab():
    return load(LAB)


def test_the_lab_file_is_valid_and_every_device_is_real(lab):
    assert set(lab.hosts) == {"rig", "vision", "optimisation"}
    procs = {name: conf for h in lab.hosts.values() for name, conf in h.processes.items()}
    assert {n: procs[n].driver for n in DEVICES} == DEVICES
    assert "windtunnel" not in procs and "cameras" not in procs  # twins only: no place on a real rig
    assert procs["optimiser"].job


def test_the_hosts_routers_connect_to_each_other_on_their_own_addresses(lab):
    routers = {h.name: h.router for h in lab.hosts.values()}
    for h in lab.hosts.values():
        assert h.router.startswith(f"tcp/{h.address}:")
        assert sorted(h.connect) == sorted(r for n, r in routers.items() if n != h.name)
        for settings in (lab.router_settings(h), lab.process_settings(h, "p"), lab.client_settings(h)):
            zenoh_config(settings)  # a malformed endpoint or key is refused here, before any socket


def test_every_input_has_an_owner_in_the_lab(lab):
    owned = set()
    for h in lab.hosts.values():
        for name, conf in h.processes.items():
            owned |= {v.name for v in conf.cls.variables(name, {**conf.cls.params, **conf.params}, conf.driver)}
    for h in lab.hosts.values():
        for name, conf in h.processes.items():
            for pattern in conf.cls.input_patterns(conf.driver):
                assert not pattern.startswith("truth."), f"{name} reads ground truth on a real rig"
                assert any(fnmatch.fnmatchcase(v, pattern) for v in owned), f"{name} reads {pattern}: no owner"
