"""A lab's credentials and its zenoh access control, made from the hosts file (issue 8).

`dsim secrets HOSTS.yaml -o DIR` writes into DIR:
- users.txt: zenoh's user/password dictionary: one user per process (its name), `router` for the
  launchers' routers, `monitor` (reads everything; cannot publish a frame, answer for a process nor
  set anything) and `operator` (a monitor that may `dsim set`); random passwords;
- ca.pem / ca.key: the lab's certificate authority; <host>.pem / .key for each host (CN the host's
  name, SAN its address and the loopback), used by its router and its processes on both ends of
  mutual TLS; monitor.pem / operator.pem (.key) for the CLI on a PC that is no host.
`access_control` is the ACL zenoh enforces in every session of the lab (`zenoh_settings`): a frame,
blob, meta/snapshot/set queryable or liveliness token of process P is refused from anyone but P (and
the routers, which have checked what they forward); `monitor` may not query any set queryable.
"""

from __future__ import annotations

import datetime
import ipaddress
import secrets
from pathlib import Path
from typing import Any

ROUTER, MONITOR, OPERATOR = "router", "monitor", "operator"
ROLES = (MONITOR, OPERATOR)
DAYS = 3650


def users(processes: list[str]) -> list[str]:
    return [*processes, ROUTER, *ROLES]


def access_control(session: str, processes: list[str]) -> dict[str, Any]:
    """zenoh's `access_control` for a session whose processes are `processes` (the users of users.txt)."""
    s = f"dsim/{session}"
    everyone = users(processes)
    rules, policies = [], []
    for p in processes:
        rules.append({"id": f"own-{p}", "permission": "deny", "flows": ["ingress"],
                      "messages": ["put", "delete", "declare_queryable", "liveliness_token"],
                      "key_exprs": [f"{s}/{kind}/{p}" for kind in ("frame", "blob", "meta", "snapshot", "set")]
                      + [f"{s}/alive/*/{p}"]})
        policies.append({"rules": [f"own-{p}"], "subjects": [u for u in everyone if u not in (p, ROUTER)]})
    rules.append({"id": "no-set", "permission": "deny", "flows": ["ingress"], "messages": ["query"],
                  "key_exprs": [f"{s}/set/**"]})
    policies.append({"rules": ["no-set"], "subjects": [MONITOR]})
    return {"enabled": True, "default_permission": "allow", "rules": rules,
            "subjects": [{"id": u, "usernames": [u]} for u in everyone], "policies": policies}


def read_users(path: Path) -> dict[str, str]:
    """user -> password of a users.txt (`user:password` lines)."""
    out = {}
    for line in path.read_text().splitlines():
        if line.strip():
            user, _, password = line.partition(":")
            out[user] = password
    return out


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))
    path.chmod(0o600)


def _cert(cn: str, key, issuer, issuer_key, addresses: list[str], ca: bool = False):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    now = datetime.datetime.now(datetime.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(issuer).public_key(key.public_key())
         .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(days=1))
         .not_valid_after(now + datetime.timedelta(days=DAYS))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
    if not ca:
        sans: list[x509.GeneralName] = [x509.DNSName(cn), x509.DNSName("localhost")]
        for a in {*addresses, "127.0.0.1"}:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(a)))
            except ValueError:
                sans.append(x509.DNSName(a))
        b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    return b.sign(issuer_key, hashes.SHA256())


def make_ca(out: Path, cn: str = "dsim lab CA"):
    """A new certificate authority in out/ca.pem, out/ca.key; returns (cert, key)."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    key = ec.generate_private_key(ec.SECP256R1())
    cert = _cert(cn, key, _name(cn), key, [], ca=True)
    (out / "ca.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(out / "ca.key", key)
    return cert, key


def make_cert(out: Path, cn: str, addresses: list[str], ca_cert, ca_key) -> None:
    """out/<cn>.pem and .key, signed by the CA."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    key = ec.generate_private_key(ec.SECP256R1())
    cert = _cert(cn, key, ca_cert.subject, ca_key, addresses)
    (out / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(out / f"{cn}.key", key)


def make_secrets(out: Path, hosts: dict[str, str], processes: list[str]) -> list[Path]:
    """The lab's users.txt, CA and certificates for `hosts` (name -> address) in `out`; the files written.
    An existing users.txt or CA is kept (new hosts get certificates from it)."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    table = out / "users.txt"
    known = read_users(table) if table.is_file() else {}
    table.write_text("".join(f"{u}:{known.get(u) or secrets.token_urlsafe(18)}\n" for u in users(processes)))
    table.chmod(0o600)
    written.append(table)
    if (out / "ca.pem").is_file() and (out / "ca.key").is_file():
        from cryptography import x509
        from cryptography.hazmat.primitives import serialization
        ca_cert = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
        ca_key = serialization.load_pem_private_key((out / "ca.key").read_bytes(), None)
    else:
        ca_cert, ca_key = make_ca(out)
        written += [out / "ca.pem", out / "ca.key"]
    for name, address in {**hosts, **{r: "127.0.0.1" for r in ROLES}}.items():
        make_cert(out, name, [address], ca_cert, ca_key)
        written += [out / f"{name}.pem", out / f"{name}.key"]
    return written
