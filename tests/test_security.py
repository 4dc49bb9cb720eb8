"""A secured session (issue 8): mutual TLS with the lab's CA, users and passwords, and the access control
that `dsim secrets` and hosts.yaml's `security` make. Refused: a client without credentials, one with a
certificate of another CA, a monitor's `dsim set` and a monitor's frame under a process's key."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
import zenoh

from dsim import codec, keys
from dsim.bus import Bus, zenoh_config
from dsim.config import load
from dsim.security import access_control, make_ca, make_cert, read_users
from tests.conftest import ROOT, Up, free_port, wait_for

pytest.importorskip("cryptography")

SESSION = "secure"


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """`dsim up` of a tunnel in a session with tls, users and acl; (Up, hosts path, secrets dir)."""
    tmp = tmp_path_factory.mktemp("lab")
    hosts = tmp / "hosts.yaml"
    hosts.write_text(f"""\
session: {SESSION}
security: {{dir: secrets, tls: true, users: true, acl: true}}
hosts:
  localhost:
    address: 127.0.0.1
    router: tcp/127.0.0.1:{free_port()}
    processes:
      tunnel: {{module: processes.tunnel}}
""")
    r = subprocess.run([sys.executable, "-m", "dsim.cli", "secrets", str(hosts), "-o", str(tmp / "secrets")],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert set(read_users(tmp / "secrets" / "users.txt")) == {"tunnel", "router", "monitor", "operator"}
    u = Up(hosts)
    try:
        wait_for(lambda: u.dsim("echo", "tunnel.V", "--once", timeout=15).returncode == 0, 30, interval=0.2,
                 what="the secured session up\n" + u.output())
        yield u, hosts, tmp / "secrets"
    finally:
        u.stop()


def _open(settings: dict) -> zenoh.Session | None:
    """A zenoh session, or None when the router refuses it."""
    try:
        return zenoh.open(zenoh_config({**settings, "extra": {**settings.get("extra", {}), "connect/timeout_ms": 3000}}))
    except zenoh.ZError:
        return None


def test_a_monitor_reads_and_an_operator_sets_but_a_monitor_may_not(lab):
    u, hosts, _ = lab
    echo = u.dsim("echo", "tunnel.V", "--once")
    assert echo.returncode == 0 and "tunnel.V" in echo.stdout
    refused = u.dsim("set", "tunnel.V_set", "12")  # as monitor, the default role
    assert refused.returncode != 0 and "did not answer" in refused.stderr
    done = u.dsim("set", "tunnel.V_set", "12", "--user", "operator")
    assert done.returncode == 0, done.stderr
    wait_for(lambda: "12" in u.dsim("echo", "tunnel.V_set", "--once").stdout, 10, what="tunnel.V_set 12")


def test_without_credentials_or_with_another_cas_certificate_the_router_refuses(lab, tmp_path):
    _, hosts, secrets = lab
    cfg = load(hosts)
    host = cfg.hosts["localhost"]
    good = cfg.client_settings(host)
    assert _open(good) is not None  # the positive control: the monitor's own settings
    anonymous = {**good, "extra": {k: v for k, v in good["extra"].items() if "usrpwd" not in k}}
    assert _open(anonymous) is None
    wrong_password = {**good, "extra": {**good["extra"], "transport/auth/usrpwd/password": "guess"}}
    assert _open(wrong_password) is None
    ca_cert, ca_key = make_ca(tmp_path, "another CA")
    make_cert(tmp_path, "monitor", ["127.0.0.1"], ca_cert, ca_key)
    tls = "transport/link/tls/"
    stranger = {**good, "extra": {**good["extra"], tls + "connect_certificate": str(tmp_path / "monitor.pem"),
                                  tls + "connect_private_key": str(tmp_path / "monitor.key")}}
    assert _open(stranger) is None
    plain = {**anonymous, "connect": [e.replace("tls/", "tcp/") for e in good["connect"]],
             "extra": {k: v for k, v in anonymous["extra"].items() if not k.startswith(tls)}}
    assert _open(plain) is None


def _forge(z: zenoh.Session, incarnation: int, value: float) -> None:
    """A frame under the tunnel's key, with its incarnation and a seq far ahead: applied if it gets through."""
    frame = codec.encode_frame("tunnel", incarnation, 10**6, time.time_ns(), 0,
                               [("tunnel.V_set", 10**6, time.time_ns(), value)])
    for _ in range(5):
        z.put(keys.frame(SESSION, "tunnel"), frame)


def test_only_the_owner_may_publish_its_frames(lab):
    u, hosts, secrets = lab
    cfg = load(hosts)
    host = cfg.hosts["localhost"]
    reader = Bus(SESSION, "reader", zenoh_settings=cfg.client_settings(host), inputs=["tunnel.*"], observer=True).open()
    try:
        first = wait_for(lambda: reader.read("tunnel.V"), 10, what="tunnel.V at the reader")
        incarnation = first.incarnation
        monitor = _open(cfg.client_settings(host))
        _forge(monitor, incarnation, 39.0)
        # bounded: three more of the tunnel's own updates (10 Hz) reach the reader after the forged frames
        wait_for(lambda: reader.read("tunnel.V").seq >= first.seq + 3, 10, what="three more tunnel.V")
        assert reader.value("tunnel.V_set") != 39.0
        monitor.close()
        # the control: the same frame from the owner's credentials is taken, so the refusal above is the ACL's
        owner = cfg.process_settings(host, "tunnel")
        owner = _open({**owner, "mode": "client", "listen": []})
        _forge(owner, incarnation, 38.0)
        wait_for(lambda: reader.value("tunnel.V_set") == 38.0, 10, what="the owner's frame")
        owner.close()
    finally:
        reader.close()


def test_the_acl_gives_each_process_its_own_keys():
    acl = access_control("lab", ["servos", "optimiser"])
    policies = {p["rules"][0]: p["subjects"] for p in acl["policies"]}
    assert sorted(policies["own-servos"]) == ["monitor", "operator", "optimiser"]  # not servos, not the routers
    assert policies["no-set"] == ["monitor"]
    rule = next(r for r in acl["rules"] if r["id"] == "own-servos")
    assert "dsim/lab/frame/servos" in rule["key_exprs"] and rule["flows"] == ["ingress"]
    assert json.dumps(acl)  # zenoh takes it as JSON5
