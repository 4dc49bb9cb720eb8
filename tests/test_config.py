"""hosts.yaml: the default file loads, and every class of mistake is reported with its place."""

from __future__ import annotations

import socket
import textwrap

import pytest

from dsim.config import ConfigError, load
from tests.conftest import ROOT


def hosts(tmp_path, text: str):
    p = tmp_path / "hosts.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def test_the_default_hosts_file_loads():
    cfg = load(ROOT / "hosts.yaml")
    assert cfg.session == "rig" and cfg.host(None).name == "localhost"
    assert {"tunnel", "windtunnel", "balance", "turntable", "servos", "cameras"} <= set(cfg.process_names())
    assert cfg.process("optimiser").job and cfg.process("tunnel").rate == 10.0
    host = cfg.host("localhost")
    assert cfg.process_settings(host, "p")["connect"] == [host.router]
    assert cfg.router_settings(host)["mode"] == "router"


BASE = """\
session: s
hosts:
  localhost:
    processes:
      {body}
"""


@pytest.mark.parametrize("body, words", [
    ("t: {module: processes.nope}", "processes.t.module: cannot import 'processes.nope'"),
    ("t: {module: dsim.spec}", "dsim.spec has no PROCESS"),
    ("t: {module: processes.tunnel, driver: modbus}", "unknown driver 'modbus' for processes.tunnel (known: sim, manual, pitot)"),
    ("t: {module: processes.tunnel, rate: fast}", "processes.t.rate: expected a number > 0"),
    ("t: {module: processes.tunnel, rate: -1}", "processes.t.rate: expected a number > 0"),
    ("t: {module: processes.tunnel, restart: {max: -1}}", "restart.max: expected an integer >= 0"),
    ("t: {module: processes.tunnel, restart: {tries: 1}}", "restart.tries: unknown key"),
    ("t: {module: processes.tunnel, params: {V: fast}}", "params.V: expected float, got 'fast'"),
    ("t: {module: processes.tunnel, params: {seed: 1.5}}", "params.seed: expected int"),
    ("t: {module: processes.tunnel, params: {chord: 1}}", "params.chord: unknown parameter of Tunnel"),
    ("t: {module: processes.tunnel, params: {V: 99}}", "V = 99.0 m/s is outside 0..40"),
    ("t: {module: processes.tunnel, colour: red}", "processes.t.colour: unknown key"),
    ("t: {module: processes.tunnel, job: yes please}", "job: expected true or false"),
    ("t: {module: processes.tunnel, nice: -5}", "processes.t.nice: expected an integer in 0..19"),
    ("t: {module: processes.tunnel, nice: 2.5}", "processes.t.nice: expected an integer in 0..19"),
    ("c: {module: processes.control, nice: 5}", "processes.c.nice: must be 0 for processes.control: the actuators obey"),
    ("t: {module: processes.tunnel, realtime: 99}", "processes.t.realtime: expected an integer in 0..98"),
    ("t: {module: processes.tunnel, realtime: true}", "processes.t.realtime: expected an integer in 0..98"),
    ("t: {module: processes.trainer, realtime: 5}", "processes.t.realtime: a real-time process has no nice"),
    ("t: {module: processes.tunnel}\n      u: {module: processes.tunnel}",
     "variable tunnel.V has two owners (t and u)"),
    ("t-1: {module: processes.tunnel}", "a process name is letters"),
    # the simulated rig's physics parameters
    ("w: {module: processes.windtunnel, params: {chord: -0.3}}", "processes.w.params: chord = -0.3 must be > 0"),
    ("w: {module: processes.windtunnel, params: {preset: nope}}", "preset 'nope' is unknown (known: physical, paper)"),
    ("w: {module: processes.windtunnel, params: {root_leak: 2.0}}", "root_leak = 2.0 must be in 0..1"),
    ("s: {module: processes.servos, params: {backlash_deg: -1.0}}", "backlash_deg = -1.0 must be >= 0"),
    ("b: {module: processes.balance, params: {white: [1, -2, 0]}}", "Fy.white = -2.0 must be >= 0"),
    ("r: {module: processes.turntable, params: {encoder_count_deg: 0.0}}", "encoder_count_deg = 0.0 must be > 0"),
])
def test_mistakes_are_named(tmp_path, body, words):
    with pytest.raises(ConfigError) as err:
        load(hosts(tmp_path, BASE.format(body=body)))
    assert words in str(err.value)


def test_every_problem_is_listed_at_once(tmp_path):
    with pytest.raises(ConfigError) as err:
        load(hosts(tmp_path, BASE.format(body="t: {module: processes.tunnel, rate: 0, driver: x, spin_us: -1}")))
    assert "3 problems" in str(err.value)


def test_a_process_name_on_two_hosts(tmp_path):
    text = """\
    session: s
    hosts:
      a: {processes: {t: {module: processes.tunnel}}}
      b: {processes: {t: {module: processes.demo.wave}}}
    """
    with pytest.raises(ConfigError, match="already used on host a"):
        load(hosts(tmp_path, text))


@pytest.mark.parametrize("text, words", [
    ("session: [x\n", "not valid YAML"),
    ("- a\n", "expected a mapping"),
    ("session: 'has space'\nhosts: {a: {}}\n", "session: expected a name"),
    ("session: s\nhosts: {}\n", "hosts: expected a mapping"),
    ("session: s\nsync_period_ms: 0\nhosts: {a: {}}\n", "sync_period_ms: expected a number > 0"),
    ("session: s\nzenoh: {mode: router}\nhosts: {a: {}}\n", "zenoh.mode: expected peer or client, got 'router'"),
    ("session: s\nzenoh: {scouting: true}\nhosts: {a: {}}\n", "zenoh.scouting: unknown key"),
    ("session: s\nhosts: {a: {connect: tcp/x}}\n", "hosts.a.connect: expected a list of strings"),
    ("session: s\nhsots: {}\nhosts: {a: {}}\n", "hsots: unknown key"),
])
def test_file_level_mistakes(tmp_path, text, words):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        load(hosts(tmp_path, text))


def test_missing_file_and_unknown_host(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load(tmp_path / "absent.yaml")
    cfg = load(hosts(tmp_path, "session: s\nhosts: {rig: {}, vision: {}}\n"))
    with pytest.raises(ConfigError, match="unknown host 'optimiser' \\(hosts: rig, vision\\)"):
        cfg.host("optimiser")


def test_the_host_matching_this_machine_is_the_default(tmp_path):
    me = socket.gethostname()
    cfg = load(hosts(tmp_path, f"session: s\nhosts: {{rig: {{}}, vision: {{hostnames: [{me}]}}}}\n"))
    assert cfg.this_host() == "vision"
    cfg = load(hosts(tmp_path, "session: s\nhosts: {rig: {}, localhost: {}}\n"))
    assert cfg.this_host() == "localhost"


def test_truth_outside_the_sim_driver_is_refused(tmp_path, monkeypatch):
    import sys
    import types

    from dsim import Process, Var

    class Leaky(Process):
        inputs = ("truth.z",)
        outputs = (Var("leaky.x"),)

    mod = types.ModuleType("leaky_mod")
    mod.PROCESS = Leaky
    monkeypatch.setitem(sys.modules, "leaky_mod", mod)
    with pytest.raises(ConfigError, match=r"truth.z: truth.\* belongs in sim_outputs/sim_inputs"):
        load(hosts(tmp_path, BASE.format(body="leaky: {module: leaky_mod}")))


def test_sim_variables_only_with_the_sim_driver():
    from dsim import Process, Var

    class Twin(Process):
        drivers = ("sim", "real")
        outputs = (Var("twin.x"),)
        sim_outputs = (Var("truth.y"),)
        sim_inputs = ("truth.z",)

    assert [v.name for v in Twin.variables("twin", {}, "sim")] == ["twin.x", "truth.y", "twin.health"]
    assert [v.name for v in Twin.variables("twin", {}, "real")] == ["twin.x", "twin.health"]
    assert Twin.input_patterns("real") == ()
    Twin.check_truth()
