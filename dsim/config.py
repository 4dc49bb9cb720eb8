"""hosts.yaml: the deployment as data, validated on load with errors that name the place and the rule."""

from __future__ import annotations

import importlib
import os
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .security import MONITOR, ROLES, ROUTER, access_control, read_users
from .runtime import Process

NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
TOP_KEYS = {"session", "sync_period_ms", "zenoh", "security", "hosts"}
SECURITY_KEYS = {"dir", "tls", "users", "acl"}
ZENOH_KEYS = {"mode", "multicast", "extra"}
HOST_KEYS = {"address", "hostnames", "router", "connect", "processes"}
PROC_KEYS = {"module", "driver", "rate", "spin_us", "nice", "realtime", "job", "restart", "params"}
RESTART_KEYS = {"max", "backoff_s"}


class ConfigError(ValueError):
    """hosts.yaml is not valid; the message lists every problem found."""


@dataclass
class ProcessConf:
    name: str
    host: str
    module: str
    cls: type[Process]
    driver: str = "sim"
    rate: float | None = None
    spin_us: float = 0.0
    nice: int = 0
    realtime: int = 0
    job: bool = False
    restart_max: int = 5
    restart_backoff_s: float = 0.2
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class Host:
    name: str
    address: str = "127.0.0.1"
    hostnames: list[str] = field(default_factory=list)
    router: str = "tcp/127.0.0.1:7447"
    connect: list[str] = field(default_factory=list)
    processes: dict[str, ProcessConf] = field(default_factory=dict)


@dataclass
class Security:
    """hosts.yaml `security`: what `dsim secrets` made in `dir` (relative to the hosts file), and what to use."""

    dir: Path
    tls: bool = False  # tls/ endpoints, mutual TLS with the lab's CA (each host's certificate)
    users: bool = False  # user/password authentication (users.txt)
    acl: bool = False  # zenoh access control (dsim/security.py), needs users

    def file(self, name: str) -> str:
        return str(self.dir / name)


@dataclass
class Config:
    path: Path
    session: str
    sync_period_ms: float = 1.0
    mode: str = "peer"  # how processes join: peer (direct links between them) or client (all via the router)
    multicast: bool = False
    zenoh_extra: dict[str, Any] = field(default_factory=dict)
    security: Security | None = None
    hosts: dict[str, Host] = field(default_factory=dict)
    everyone: list[str] = field(default_factory=list)  # every process of the file (`load(only=...)` too)

    def process(self, name: str) -> ProcessConf:
        for host in self.hosts.values():
            if name in host.processes:
                return host.processes[name]
        raise ConfigError(f"{self.path}: no process named {name!r} (there are: {', '.join(self.process_names())})")

    def process_names(self) -> list[str]:
        return [p for h in self.hosts.values() for p in h.processes]

    def host(self, name: str | None) -> Host:
        """The named host, else the one matching this machine, else `localhost`."""
        if name is None:
            name = self.this_host()
        if name not in self.hosts:
            raise ConfigError(f"{self.path}: unknown host {name!r} (hosts: {', '.join(self.hosts)})")
        return self.hosts[name]

    def this_host(self) -> str:
        me = {socket.gethostname(), socket.getfqdn()}
        for h in self.hosts.values():
            if me & set(h.hostnames) or h.name in me:
                return h.name
        return "localhost" if "localhost" in self.hosts else next(iter(self.hosts))

    # zenoh settings for the three kinds of participant
    def router_settings(self, host: Host) -> dict[str, Any]:
        return self._secure({"mode": "router", "listen": [host.router], "connect": list(host.connect),
                             "multicast": self.multicast}, ROUTER, host.name)

    def process_settings(self, host: Host, process: str) -> dict[str, Any]:
        listen = [f"tcp/{host.address}:0"] if self.mode == "peer" else []
        return self._secure({"mode": self.mode, "listen": listen, "connect": [host.router],
                             "multicast": self.multicast}, process, host.name)

    def client_settings(self, host: Host, connect: list[str] | None = None, user: str = MONITOR,
                        password: str | None = None) -> dict[str, Any]:
        """A CLI's: with `security.users`, as `user` (a role: monitor or operator), its password given or
        read from users.txt."""
        return self._secure({"mode": "client", "connect": connect or [host.router], "multicast": False},
                            user, user if user in ROLES else host.name, password)

    def _secure(self, settings: dict[str, Any], user: str, cert: str, password: str | None = None) -> dict[str, Any]:
        """`settings` with the `security` of the file: tls/ endpoints and certificates, user and password,
        the access control; `user` is who connects, `cert` the name of its certificate."""
        extra = dict(self.zenoh_extra)
        sec = self.security
        if sec is None:
            return {**settings, "extra": extra}
        needed = (["users.txt"] if sec.users else []) + ([f"{cert}.pem"] if sec.tls else [])
        missing = [n for n in needed if not Path(sec.file(n)).is_file()]
        if missing:
            raise ConfigError(f"{self.path}: security.dir {sec.dir} has no {', '.join(missing)} (make them with "
                              f"`dsim secrets {self.path} -o {sec.dir}`)")
        if sec.tls:
            for key in ("listen", "connect"):
                settings[key] = [e.replace("tcp/", "tls/", 1) for e in settings.get(key, [])]
            tls = "transport/link/tls/"
            extra.update({tls + "root_ca_certificate": sec.file("ca.pem"), tls + "enable_mtls": True,
                          tls + "listen_certificate": sec.file(f"{cert}.pem"),
                          tls + "listen_private_key": sec.file(f"{cert}.key"),
                          tls + "connect_certificate": sec.file(f"{cert}.pem"),
                          tls + "connect_private_key": sec.file(f"{cert}.key")})
        if sec.users:
            table = Path(sec.file("users.txt"))
            if password is None:
                known = read_users(table)
                if user not in known:
                    raise ConfigError(f"{table}: no password for {user!r} (run `dsim secrets {self.path} -o {sec.dir}`,"
                                      " or give the role's password)")
                password = known[user]
            auth = "transport/auth/usrpwd/"
            extra.update({auth + "user": user, auth + "password": password})
            if settings["mode"] != "client":  # who accepts connections checks them
                extra[auth + "dictionary_file"] = str(table)
        if sec.acl:
            extra["access_control"] = access_control(self.session, self.everyone)
        return {**settings, "extra": extra}


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_params(where: str, cls: type[Process], params: Any, errors: list[str]) -> dict[str, Any]:
    if params is None:
        return {}
    if not isinstance(params, dict):
        errors.append(f"{where}.params: expected a mapping, got {type(params).__name__}")
        return {}
    out = {}
    for key, value in params.items():
        if key not in cls.params:
            errors.append(f"{where}.params.{key}: unknown parameter of {cls.__name__} "
                          f"(known: {', '.join(sorted(cls.params)) or 'none'})")
            continue
        default = cls.params[key]
        ok = (default is None or (isinstance(default, bool) and isinstance(value, bool))
              or (not isinstance(default, bool) and isinstance(default, float) and _number(value))
              or (not isinstance(default, bool) and isinstance(default, int) and isinstance(value, int)
                  and not isinstance(value, bool))
              or (isinstance(default, (str, list, dict)) and isinstance(value, type(default))))
        if not ok:
            errors.append(f"{where}.params.{key}: expected {type(default).__name__}, got {value!r}")
            continue
        out[key] = float(value) if isinstance(default, float) else value
    try:
        cls.check_params({**cls.params, **out})
    except ValueError as exc:
        errors.append(f"{where}.params: {exc}")
    return out


def _load_class(where: str, module: Any, errors: list[str]) -> type[Process] | None:
    if not isinstance(module, str) or not module:
        errors.append(f"{where}.module: expected a module path such as processes.tunnel, got {module!r}")
        return None
    try:
        mod = importlib.import_module(module)
    except Exception as exc:  # noqa: BLE001 - any import failure is a config error to report
        errors.append(f"{where}.module: cannot import {module!r} ({type(exc).__name__}: {exc})")
        return None
    cls = getattr(mod, "PROCESS", None)
    if not (isinstance(cls, type) and issubclass(cls, Process)):
        errors.append(f"{where}.module: {module} has no PROCESS (a dsim.Process subclass)")
        return None
    return cls


def _process(where: str, name: str, host: str, raw: Any, errors: list[str]) -> ProcessConf | None:
    if not isinstance(raw, dict):
        errors.append(f"{where}: expected a mapping, got {type(raw).__name__}")
        return None
    for key in set(raw) - PROC_KEYS:
        errors.append(f"{where}.{key}: unknown key (known: {', '.join(sorted(PROC_KEYS))})")
    cls = _load_class(where, raw.get("module"), errors)
    if cls is None:
        return None
    conf = ProcessConf(name=name, host=host, module=raw["module"], cls=cls)
    driver = raw.get("driver", "sim")
    if driver not in cls.drivers:
        errors.append(f"{where}.driver: unknown driver {driver!r} for {raw['module']} (known: {', '.join(cls.drivers)})")
    conf.driver = driver
    rate = raw.get("rate", cls.rate)
    if rate is not None and not (_number(rate) and rate > 0):
        errors.append(f"{where}.rate: expected a number > 0 (Hz) or null, got {rate!r}")
    else:
        conf.rate = None if rate is None else float(rate)
    spin = raw.get("spin_us", 0)
    if not (_number(spin) and 0 <= spin <= 1000):
        errors.append(f"{where}.spin_us: expected a number in 0..1000, got {spin!r}")
    else:
        conf.spin_us = float(spin)
    nice = raw.get("nice", cls.nice)
    if not (isinstance(nice, int) and not isinstance(nice, bool) and 0 <= nice <= 19):
        errors.append(f"{where}.nice: expected an integer in 0..19 (how much lower than the timed loops "
                      f"its CPU priority is), got {nice!r}")
    elif nice and cls.commands:
        errors.append(f"{where}.nice: must be 0 for {raw['module']}: the actuators obey its "
                      f"{', '.join(cls.commands)} and go to their safe state when it falls silent")
    else:
        conf.nice = nice
    rt = raw.get("realtime", 0)
    if not (isinstance(rt, int) and not isinstance(rt, bool) and 0 <= rt <= 98):
        errors.append(f"{where}.realtime: expected an integer in 0..98 (its SCHED_FIFO priority; 0: none), got {rt!r}")
    elif rt and conf.nice:
        errors.append(f"{where}.realtime: a real-time process has no nice (it runs before every other one)")
    else:
        conf.realtime = rt
    job = raw.get("job", False)
    if not isinstance(job, bool):
        errors.append(f"{where}.job: expected true or false, got {job!r}")
    conf.job = bool(job)
    restart = raw.get("restart", {}) or {}
    if not isinstance(restart, dict):
        errors.append(f"{where}.restart: expected a mapping with max and backoff_s, got {restart!r}")
    else:
        for key in set(restart) - RESTART_KEYS:
            errors.append(f"{where}.restart.{key}: unknown key (known: max, backoff_s)")
        mx, backoff = restart.get("max", 5), restart.get("backoff_s", 0.2)
        if not (isinstance(mx, int) and not isinstance(mx, bool) and mx >= 0):
            errors.append(f"{where}.restart.max: expected an integer >= 0, got {mx!r}")
        elif not (_number(backoff) and backoff >= 0):
            errors.append(f"{where}.restart.backoff_s: expected a number >= 0, got {backoff!r}")
        else:
            conf.restart_max, conf.restart_backoff_s = mx, float(backoff)
    conf.params = _check_params(where, cls, raw.get("params"), errors)
    try:
        cls.check_truth()
    except ValueError as exc:
        errors.append(f"{where}.module: {exc}")
    return conf


def _security(raw: Any, path: Path, errors: list[str]) -> Security | None:
    if not isinstance(raw, dict) or not isinstance(raw.get("dir"), str):
        errors.append("security: expected a mapping with dir (what `dsim secrets` made) and tls, users, acl")
        return None
    for key in set(raw) - SECURITY_KEYS:
        errors.append(f"security.{key}: unknown key (known: {', '.join(sorted(SECURITY_KEYS))})")
    flags = {}
    for key in ("tls", "users", "acl"):
        flags[key] = raw.get(key, False)
        if not isinstance(flags[key], bool):
            errors.append(f"security.{key}: expected true or false, got {flags[key]!r}")
    sec = Security(path.parent / raw["dir"], **{k: bool(v) for k, v in flags.items()})
    if sec.acl and not sec.users:
        errors.append("security.acl: needs users (the access control tells processes apart by their user)")
    return sec


def load(path: str | os.PathLike, only: str | None = None) -> Config:
    """Load and validate a hosts file; raises ConfigError listing every problem.

    only: load that one process (and the file's structure), not the modules of the others: what a process
    that `dsim up` starts needs, when `dsim up` has checked the whole file (a restart within a second)."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    errors: list[str] = []
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping with session and hosts")
    for key in set(raw) - TOP_KEYS:
        errors.append(f"{key}: unknown key (known: {', '.join(sorted(TOP_KEYS))})")
    session = raw.get("session")
    if not (isinstance(session, str) and NAME.match(session)):
        errors.append(f"session: expected a name of letters, digits and _, got {session!r}")
    cfg = Config(path=path, session=str(session))
    period = raw.get("sync_period_ms", 1.0)
    if not (_number(period) and period > 0):
        errors.append(f"sync_period_ms: expected a number > 0, got {period!r}")
    else:
        cfg.sync_period_ms = float(period)
    z = raw.get("zenoh", {}) or {}
    if not isinstance(z, dict):
        errors.append("zenoh: expected a mapping")
    else:
        for key in set(z) - ZENOH_KEYS:
            errors.append(f"zenoh.{key}: unknown key (known: {', '.join(sorted(ZENOH_KEYS))})")
        if z.get("mode", "peer") not in ("peer", "client"):
            errors.append(f"zenoh.mode: expected peer or client, got {z['mode']!r}")
        else:
            cfg.mode = z.get("mode", "peer")
        if not isinstance(z.get("multicast", False), bool):
            errors.append(f"zenoh.multicast: expected true or false, got {z['multicast']!r}")
        cfg.multicast = bool(z.get("multicast", False))
        if not isinstance(z.get("extra", {}) or {}, dict):
            errors.append("zenoh.extra: expected a mapping of zenoh config paths to values")
        else:
            cfg.zenoh_extra = dict(z.get("extra") or {})
    sec = raw.get("security")
    if sec is not None:
        cfg.security = _security(sec, path, errors)
    hosts = raw.get("hosts")
    if not isinstance(hosts, dict) or not hosts:
        errors.append("hosts: expected a mapping of host names to hosts")
        hosts = {}
    owners: dict[str, str] = {}
    seen: dict[str, str] = {}
    for hname, hraw in hosts.items():
        where = f"hosts.{hname}"
        if not (isinstance(hname, str) and NAME.match(hname)):
            errors.append(f"{where}: a host name is letters, digits and _")
            continue
        if not isinstance(hraw, dict):
            errors.append(f"{where}: expected a mapping")
            continue
        for key in set(hraw) - HOST_KEYS:
            errors.append(f"{where}.{key}: unknown key (known: {', '.join(sorted(HOST_KEYS))})")
        host = Host(name=hname)
        for key in ("address", "router"):
            if key in hraw:
                if not isinstance(hraw[key], str) or not hraw[key]:
                    errors.append(f"{where}.{key}: expected a string, got {hraw[key]!r}")
                else:
                    setattr(host, key, hraw[key])
        for key in ("connect", "hostnames"):
            value = hraw.get(key, []) or []
            if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
                errors.append(f"{where}.{key}: expected a list of strings, got {value!r}")
            else:
                setattr(host, key, list(value))
        procs = hraw.get("processes", {}) or {}
        if not isinstance(procs, dict):
            errors.append(f"{where}.processes: expected a mapping of process names")
            procs = {}
        for pname, praw in procs.items():
            pwhere = f"{where}.processes.{pname}"
            if not (isinstance(pname, str) and NAME.match(pname)):
                errors.append(f"{pwhere}: a process name is letters, digits and _")
                continue
            if pname in seen:
                errors.append(f"{pwhere}: the name {pname!r} is already used on host {seen[pname]}")
                continue
            seen[pname] = hname
            cfg.everyone.append(pname)
            if only is not None and pname != only:
                continue
            conf = _process(pwhere, pname, hname, praw, errors)
            if conf is None:
                continue
            host.processes[pname] = conf
            for var in conf.cls.variables(pname, {**conf.cls.params, **conf.params}, conf.driver):
                if var.name in owners:
                    errors.append(f"{pwhere}: variable {var.name} has two owners ({owners[var.name]} and {pname})")
                else:
                    owners[var.name] = pname
        cfg.hosts[hname] = host
    if errors:
        raise ConfigError(f"{path}: {len(errors)} problem{'s' if len(errors) > 1 else ''}:\n"
                          + "\n".join(f"  - {e}" for e in errors))
    return cfg
