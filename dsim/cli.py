"""The `dsim` command: up, ls, echo, hz, monitor, set, record, replay (verbs as in `ros2 topic`)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

from . import __version__, keys
from .bus import Bus, Sample
from .config import Config, ConfigError, Host, load
from .spec import Var, VarError

DISCOVERY_S = 1.5


class CliError(Exception):
    """A user-facing failure: printed as `error: ...`, exit code 1."""


# ---------------------------------------------------------------- connecting
def _config(args: argparse.Namespace) -> tuple[Config, Host]:
    cfg = load(args.file)
    return cfg, cfg.host(args.host)


def _client(cfg: Config, host: Host, args: argparse.Namespace) -> dict:
    """The CLI's zenoh settings: with the file's `security`, as --user (a role), its password from
    DSIM_PASSWORD or the lab's users.txt."""
    try:
        return cfg.client_settings(host, args.connect, user=args.user, password=os.environ.get("DSIM_PASSWORD"))
    except ConfigError as exc:
        raise CliError(str(exc)) from None


def connect(args: argparse.Namespace, inputs: tuple[str, ...] = (), poll: float | None = None) -> Bus:
    """An observer on the session of the hosts file: no variables, no token, not listed by `dsim ls`."""
    cfg, host = _config(args)
    settings = _client(cfg, host, args)
    bus = Bus(cfg.session, f"cli{os.getpid()}", host=host.name, zenoh_settings=settings, inputs=inputs,
              observer=True, poll=poll)
    try:
        bus.open()
    except zenoh.ZError as exc:
        raise CliError(f"cannot reach session {cfg.session} at {', '.join(settings['connect'])} "
                       f"(is `dsim up` running?): {exc}".split(" at /")[0]) from None
    return bus


def alive(bus: Bus) -> dict[str, str]:
    """process -> host of every live process token."""
    out = {}
    for reply in bus.z.liveliness().get(f"dsim/{bus.session_name}/alive/**", timeout=DISCOVERY_S):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            out[parts[-1]] = parts[-2]
    return out


def metas(bus: Bus) -> dict[str, dict[str, Any]]:
    found = {}
    for ok, meta in bus.query(f"dsim/{bus.session_name}/meta/*", timeout=DISCOVERY_S):
        if ok and isinstance(meta, dict) and "process" in meta:
            found[meta["process"]] = meta
    if not found:
        raise CliError(f"session {bus.session_name} has no processes (is `dsim up` running?)")
    return found


def find_var(bus: Bus, name: str) -> tuple[Var, dict[str, Any]]:
    """The spec of `name` and the meta of its owner, or a CliError listing close names."""
    everything = metas(bus)
    for meta in everything.values():
        for d in meta.get("variables", []):
            if d.get("name") == name:
                return Var.from_dict(d), meta
    names = sorted(d["name"] for m in everything.values() for d in m.get("variables", []))
    prefix = name.split(".")[0] + "."
    close = [n for n in names if n.startswith(prefix)] or names[:12]
    raise CliError(f"no variable {name} in session {bus.session_name} (try: {', '.join(close)})")


def snapshot(bus: Bus, process: str) -> dict[str, Sample]:
    """The latest value of each of a process's variables, asked of the process (`?latest`: not the stream
    history a late joiner gets, which for the cameras is megabytes that the owner packs holding its GIL)."""
    key = keys.snapshot(bus.session_name, process) + "?latest"
    for frame in bus.snapshots(key, timeout=DISCOVERY_S, arrays=True):
        return {name: Sample(v, t_ns, seq, frame.incarnation) for name, seq, t_ns, v in frame.entries}
    return {}


def health(bus: Bus, process: str) -> dict[str, Any]:
    s = snapshot(bus, process).get(f"{process}.health")
    try:
        return json.loads(s.value) if s is not None else {}
    except (TypeError, ValueError):
        return {}


def show(value: Any, precision: int = 4) -> str:
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=precision, separator=", ", max_line_width=10_000, threshold=64)
    if isinstance(value, float):
        return f"{value:.{precision}g}"
    if isinstance(value, bytes):
        return f"<{len(value)} bytes>"
    return str(value)


def plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, bytes):
        return value.hex()
    return value


# ---------------------------------------------------------------- verbs
def cmd_up(args: argparse.Namespace) -> int:
    from .launcher import LaunchError, Launcher

    cfg, host = _config(args)
    if not host.processes:
        raise CliError(f"host {host.name} in {cfg.path} has no processes")
    try:
        return Launcher(cfg, host, fork=not args.spawn, resume=args.resume).run()
    except LaunchError as exc:
        raise CliError(str(exc)) from None


def cmd_secrets(args: argparse.Namespace) -> int:
    from .security import make_secrets

    cfg = load(args.hosts_file or args.file)
    out = Path(args.output)
    try:
        written = make_secrets(out, {h.name: h.address for h in cfg.hosts.values()}, cfg.everyone)
    except ImportError as exc:
        raise CliError(f"dsim secrets needs the cryptography package ({exc})") from None
    print(f"{len(written)} files in {out}: users.txt (keep it to the lab's PCs), the CA and a certificate per host "
          f"and role. In {cfg.path}: security: {{dir: {os.path.relpath(out, cfg.path.parent)}, tls: true, "
          "users: true, acl: true}")
    return 0


def cmd_ls(args: argparse.Namespace) -> int:
    bus = connect(args)
    try:
        everything = metas(bus)  # first: a client's first liveliness query can come back before tokens are known
        tokens = alive(bus)
        rows = []
        for name in sorted(set(tokens) | set(everything)):
            m = everything.get(name, {})
            h = health(bus, name) if name in everything else {}
            rows.append([name, tokens.get(name, m.get("host", "?")), str(m.get("pid", "?")),
                         "yes" if name in tokens else "no", f"{m.get('rate') or 0:g}",
                         f"{h.get('rate_hz', 0.0):.1f}", f"{h.get('cpu_pct', 0.0):.1f}",
                         str(h.get("overruns", "")), h.get("state", "?"), (h.get("last_error") or "")[:60]])
        if args.json:
            print(json.dumps({"processes": everything, "alive": tokens}, default=plain))
            return 0
        _table(["process", "host", "pid", "alive", "rate", "achieved", "cpu%", "overruns", "state", "last error"],
               rows)
        print()
        vrows = []
        for name, m in sorted(everything.items()):
            for d in m.get("variables", []):
                vrows.append([d["name"], name, d["kind"], d["dtype"], str(tuple(d["shape"])), d["unit"],
                              "yes" if d.get("settable") else "", d.get("description", "")[:50]])
        _table(["variable", "owner", "kind", "dtype", "shape", "unit", "settable", "description"], sorted(vrows))
        return 0
    finally:
        bus.close()


def _table(header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)] if rows else [len(h) for h in header]
    for r in [header, *rows]:
        print("  ".join(str(x).ljust(w) for x, w in zip(r, widths)).rstrip())


def _subscribe(args: argparse.Namespace) -> tuple[Bus, Var]:
    probe = connect(args)
    try:
        spec, _ = find_var(probe, args.var)
    finally:
        probe.close()
    bus = connect(args, inputs=(args.var,))
    return bus, spec


def cmd_echo(args: argparse.Namespace) -> int:
    bus, spec = _subscribe(args)
    try:
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        last = -1
        while deadline is None or time.monotonic() < deadline:
            if spec.kind == "stream":
                bus.wait(args.var, newer_than=max(last, 0), timeout=0.5)
                samples = bus.take(args.var)
                if last < 0 and not samples and bus.read(args.var) is not None:
                    samples = [bus.read(args.var)]
            else:
                s = bus.wait(args.var, newer_than=last if last >= 0 else -1, timeout=0.5)
                samples = [s] if s is not None else []
            for s in samples:
                last = max(last, s.seq)
                if args.json:
                    print(json.dumps({"var": args.var, "t_ns": s.t_ns, "seq": s.seq, "value": plain(s.value)}))
                else:
                    stamp = time.strftime("%H:%M:%S", time.localtime(s.t_ns / 1e9)) + f".{s.t_ns // 1000 % 10**6:06d}"
                    unit = f" {spec.unit}" if spec.unit else ""
                    print(f"{stamp}  seq {s.seq}  age {s.age * 1e3:.1f} ms  {args.var} = {show(s.value)}{unit}")
                sys.stdout.flush()
                if args.once:
                    return 0
        if last < 0:
            raise CliError(f"no value of {args.var} arrived within {args.timeout:g} s")
        return 0
    finally:
        bus.close()


def cmd_hz(args: argparse.Namespace) -> int:
    bus, spec = _subscribe(args)
    try:
        times: list[float] = []
        start = time.monotonic()
        report = start + 1.0
        last = None
        while args.duration is None or time.monotonic() - start < args.duration:
            if spec.kind == "stream":
                bus.wait(args.var, timeout=0.2)
                times += [s.t_ns * 1e-9 for s in bus.take(args.var)]
            else:
                s = bus.wait(args.var, newer_than=last, timeout=0.2)
                if s is not None:
                    last = s.seq
                    times.append(s.t_ns * 1e-9)
            times = times[-args.window:]
            if time.monotonic() >= report:
                report += 1.0
                if len(times) < 2:
                    print(f"{args.var}: no new messages")
                else:
                    dt = np.diff(times)
                    print(f"{args.var}: average rate {1.0 / dt.mean():.2f} Hz  min {dt.min() * 1e3:.3f} ms  "
                          f"max {dt.max() * 1e3:.3f} ms  std dev {dt.std() * 1e3:.3f} ms  window {len(times)}")
                sys.stdout.flush()
        if len(times) < 2:
            raise CliError(f"{args.var} did not update during {args.duration:g} s")
        return 0
    finally:
        bus.close()


def parse_value(text: str, spec: Var) -> Any:
    """A command-line value for `spec` (YAML scalars and lists; bytes as text or 0x-hex); the owner validates."""
    if spec.dtype == "str":
        return text
    if spec.dtype == "bytes":
        try:
            return bytes.fromhex(text[2:]) if text.startswith("0x") else text.encode()
        except ValueError:
            raise CliError(f"cannot parse {text!r} as hex bytes for {spec.name}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        raise CliError(f"cannot parse {text!r} as a value for {spec.name} ({spec.dtype}, shape {spec.shape})") \
            from None


def cmd_set(args: argparse.Namespace) -> int:
    bus = connect(args)
    try:
        spec, meta = find_var(bus, args.var)
        value = parse_value(args.value, spec)
        try:
            answer = bus.request_set(meta["process"], args.var, value)
        except VarError as exc:
            raise CliError(str(exc)) from None
        print(f"{meta['process']}: {args.var} = {show(answer['value'])} (seq {answer['seq']})")
        return 0
    finally:
        bus.close()


def cmd_monitor(args: argparse.Namespace) -> int:
    from .monitor import run_monitor

    # the monitor samples snapshots 4 times a second rather than taking in every frame of the session:
    # it must not load the machine that runs the experiment
    bus = connect(args, inputs=("*",), poll=0.25)
    try:
        return run_monitor(bus, duration=args.duration)
    finally:
        bus.close()


def cmd_record(args: argparse.Namespace) -> int:
    from .recording import record

    bus = connect(args, inputs=tuple(args.patterns) or ("*",))
    try:
        n = record(bus, args.output, duration=args.duration)
    except OSError as exc:
        raise CliError(f"cannot record to {args.output}: {exc}") from None
    finally:
        bus.close()
    print(f"recorded {n} messages to {args.output}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from .recording import replay

    cfg, host = _config(args)
    try:
        n = replay(args.input, cfg.session, _client(cfg, host, args), rate=args.rate)
    except (OSError, ValueError) as exc:
        raise CliError(f"cannot replay {args.input}: {exc}") from None
    print(f"replayed {n} messages from {args.input}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="dsim", description="A shared-variable bus on Eclipse Zenoh.")
    ap.add_argument("--version", action="version", version=f"dsim {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-f", "--file", default=os.environ.get("DSIM_HOSTS", "hosts.yaml"),
                        help="hosts file (default: $DSIM_HOSTS or ./hosts.yaml)")
    common.add_argument("--host", help="host of the hosts file (default: this machine's, else localhost)")
    common.add_argument("--connect", action="append", help="zenoh endpoint to connect to instead of the host router")
    common.add_argument("--user", default=os.environ.get("DSIM_USER", "monitor"), choices=["monitor", "operator"],
                        help="the role to connect as when the file has `security: {users: true}` (default: "
                             "$DSIM_USER, else monitor; the password: $DSIM_PASSWORD, else the lab's users.txt)")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    p = sub.add_parser("up", parents=[common], help="start every process of a host")
    p.add_argument("hosts_file", nargs="?", help="hosts file (same as -f)")
    p.add_argument("--spawn", action="store_true",
                   help="start each process as a new interpreter, not from the fork server (slower restarts)")
    p.add_argument("--resume", metavar="RUN",
                   help="take up an unfinished experiment run where an earlier launch left it (its id in the "
                        "optimiser's runs_dir, or its folder): the processes see it as $DSIM_RESUME")
    p.set_defaults(fn=cmd_up)
    p = sub.add_parser("secrets", parents=[common], help="make a lab's users, passwords and certificates")
    p.add_argument("hosts_file", nargs="?", help="hosts file (same as -f)")
    p.add_argument("-o", "--output", required=True, help="the folder to write them to")
    p.set_defaults(fn=cmd_secrets)
    p = sub.add_parser("ls", parents=[common], help="list processes and variables")
    p.add_argument("--json", action="store_true")
    p.set_defaults(fn=cmd_ls)
    p = sub.add_parser("echo", parents=[common], help="print the values of a variable")
    p.add_argument("var")
    p.add_argument("--once", action="store_true", help="print one value and exit")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--timeout", type=float, help="give up after this many seconds")
    p.set_defaults(fn=cmd_echo)
    p = sub.add_parser("hz", parents=[common], help="measure the update rate of a variable")
    p.add_argument("var")
    p.add_argument("--window", type=int, default=10_000)
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(fn=cmd_hz)
    p = sub.add_parser("monitor", parents=[common], help="live table of variables and processes")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(fn=cmd_monitor)
    p = sub.add_parser("set", parents=[common], help="ask a variable's owner to set it")
    p.add_argument("var")
    p.add_argument("value")
    p.set_defaults(fn=cmd_set)
    p = sub.add_parser("record", parents=[common], help="record variables to an MCAP file")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("patterns", nargs="*", help="variable names or glob patterns (default: all)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: Ctrl-C)")
    p.set_defaults(fn=cmd_record)
    p = sub.add_parser("replay", parents=[common], help="publish a recording back onto the bus")
    p.add_argument("input")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1.0)")
    p.set_defaults(fn=cmd_replay)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "hosts_file", None):
        args.file = args.hosts_file
    try:
        return args.fn(args)
    except (CliError, ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
