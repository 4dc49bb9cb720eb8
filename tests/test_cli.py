"""Each `dsim` verb against a running small session, and the errors users hit."""

from __future__ import annotations

import json
import re

import pytest
from mcap.reader import make_reader

from tests.conftest import Up, free_port, write_hosts


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    hosts = write_hosts(tmp_path_factory.mktemp("cli") / "hosts.yaml", """\
        tunnel:
          module: processes.tunnel
        wave:
          module: processes.demo.wave
        """, session="cli")
    u = Up(hosts)
    u.wait_alive(["tunnel", "wave"])
    yield u
    u.stop()


def test_ls_lists_processes_and_variables(session):
    r = session.dsim("ls")
    assert r.returncode == 0, r.stderr
    rows = {line.split()[0]: line.split() for line in r.stdout.splitlines() if line.strip()}
    assert rows["tunnel"][1:2] == ["localhost"] and rows["tunnel"][3] == "yes"
    assert rows["wave"][4] == "1000"
    assert re.search(r"^wave\.y\s+wave\s+stream\s+float64\s+\(3,\)\s+N", r.stdout, re.M)
    assert re.search(r"^tunnel\.V_set\s+tunnel\s+state\s+float64\s+\(\)\s+m/s\s+yes", r.stdout, re.M)


def test_echo_once_and_json(session):
    r = session.dsim("echo", "tunnel.V", "--once")
    assert r.returncode == 0 and re.search(r"seq \d+ +age [\d.]+ ms +tunnel\.V = 1[45](\.\d+)? m/s", r.stdout), r
    r = session.dsim("echo", "wave.y", "--once", "--json")
    sample = json.loads(r.stdout)
    assert sample["var"] == "wave.y" and len(sample["value"]) == 3 and sample["seq"] > 0


def test_hz_measures_the_rate(session):
    r = session.dsim("hz", "tunnel.V", "--duration", "2.5")
    rates = [float(x) for x in re.findall(r"average rate ([\d.]+) Hz", r.stdout)]
    assert r.returncode == 0 and rates and all(7 < x < 13 for x in rates[1:] or rates), r.stdout


def test_set_accepted_and_refused(session):
    r = session.dsim("set", "wave.amplitude", "2.5")
    assert r.returncode == 0 and "wave: wave.amplitude = 2.5" in r.stdout, r.stderr
    r = session.dsim("echo", "wave.amplitude", "--once")
    assert "wave.amplitude = 2.5 N" in r.stdout
    for args, words in [(("wave.amplitude", "20"), "wave refused: wave.amplitude = 20 refused: outside the limits [0, 10]"),
                        (("wave.y", "[1, 2, 3]"), "wave refused: wave.y is not settable"),
                        (("wave.amplitude", "[1, 2"), "cannot parse '[1, 2' as a value for wave.amplitude"),
                        (("wave.amplitude", "abc"), "wave refused: wave.amplitude = 'abc' refused: dtype float64"),
                        (("wave.amplitude", "[1, 2]"), "wave refused: wave.amplitude = [1, 2] refused"),
                        (("wave.nope", "1"), "no variable wave.nope in session cli (try: wave.amplitude")]:
        r = session.dsim("set", *args)
        assert r.returncode == 1 and words in r.stderr, (args, r.stderr)
    assert "wave.amplitude = 2.5 N" in session.dsim("echo", "wave.amplitude", "--once").stdout


def test_unknown_variable(session):
    r = session.dsim("echo", "tunnel.speed", "--once")
    assert r.returncode == 1 and "no variable tunnel.speed in session cli (try: tunnel.V" in r.stderr


def test_monitor_prints_plain_snapshots_when_not_a_terminal(session):
    r = session.dsim("monitor", "--duration", "2")
    assert r.returncode == 0, r.stderr
    assert "wave.y" in r.stdout and "tunnel" in r.stdout


def test_record_writes_an_mcap_the_official_reader_opens(session, tmp_path):
    out = tmp_path / "run.mcap"
    r = session.dsim("record", "-o", str(out), "wave.*", "tunnel.V", "--duration", "1.5")
    assert r.returncode == 0, r.stderr
    with open(out, "rb") as f:
        reader = make_reader(f)
        topics = {ch.topic for ch in reader.get_summary().channels.values()}
        assert {"wave.y", "tunnel.V"} <= topics and not any(t.startswith("tunnel.rho") for t in topics)
        counts = {}
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "wave.y":
                assert len(json.loads(message.data)["value"]) == 3
    assert counts["wave.y"] > 1000  # 1 kHz stream for 1.5 s, every sample


def test_replay_into_another_session_and_its_errors(session, router, tmp_path):
    out = tmp_path / "v.mcap"
    assert session.dsim("record", "-o", str(out), "tunnel.V", "--duration", "1").returncode == 0
    other = Up.__new__(Up)
    other.hosts = write_hosts(tmp_path / "other.yaml", "", session="other", port=int(router.rsplit(":", 1)[1]))
    r = other.dsim("replay", str(out), "--rate", "4")
    assert r.returncode == 0 and re.search(r"replayed \d+ messages", r.stdout), r.stderr
    for args, words in [((str(out), "--rate", "0"), "rate"), ((str(tmp_path / "absent.mcap"),), "absent.mcap")]:
        r = other.dsim("replay", *args)
        assert r.returncode == 1 and r.stderr.startswith("error: cannot replay") and words in r.stderr, r.stderr


def test_no_session_running(tmp_path):
    hosts = write_hosts(tmp_path / "hosts.yaml", "", session="none", port=free_port())
    u = Up.__new__(Up)
    u.hosts = hosts
    for verb in (("ls",), ("echo", "a.b", "--once"), ("set", "a.b", "1")):
        r = u.dsim(*verb)
        assert r.returncode == 1 and "cannot reach session none" in r.stderr and "dsim up" in r.stderr, r.stderr


def test_bad_hosts_file(tmp_path):
    bad = tmp_path / "hosts.yaml"
    bad.write_text("session: s\nhosts: {a: {processes: {t: {module: processes.nope}}}}\n")
    u = Up.__new__(Up)
    u.hosts = bad
    r = u.dsim("ls")
    assert r.returncode == 1 and "cannot import 'processes.nope'" in r.stderr


def test_a_session_with_no_processes(router, tmp_path):
    hosts = write_hosts(tmp_path / "hosts.yaml", "", session="empty", port=int(router.rsplit(":", 1)[1]))
    u = Up.__new__(Up)
    u.hosts = hosts
    for verb in (("ls",), ("echo", "a.b", "--once"), ("hz", "a.b", "--duration", "1"), ("monitor", "--duration", "2.6")):
        r = u.dsim(*verb)
        if verb[0] == "monitor":  # the monitor keeps watching an empty session and says so
            assert r.returncode == 0 and "no processes in session empty" in r.stdout, r
        else:
            assert r.returncode == 1 and "session empty has no processes" in r.stderr, (verb, r.stderr)
