"""`dsim up`: the host's router plus one OS process per process of the host, with restarts and log prefixes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import IO

import zenoh

from .bus import zenoh_config
from .config import Config, Host, ProcessConf
from .forkserver import Forked, ForkServer

STOP_GRACE_S = 5.0
STABLE_S = 60.0  # a process that ran this long before it crashed starts its restart count afresh


class LaunchError(RuntimeError):
    """The session could not be started; the message says why."""


@dataclass
class Child:
    conf: ProcessConf
    popen: subprocess.Popen | Forked | None = None
    restarts: int = 0
    started: float = 0.0
    next_start: float = 0.0
    done: bool = False
    pumps: list[threading.Thread] = field(default_factory=list)


class Launcher:
    """Starts every process of one host and keeps them running by their restart policy."""

    def __init__(self, cfg: Config, host: Host, out: IO[str] = sys.stdout, echo: bool = True,
                 fork: bool = True, resume: str | None = None) -> None:
        """fork: start the processes from a fork server (dsim/forkserver.py) that has imported their modules,
        so that a restart takes a fraction of a second; else each is a fresh interpreter. resume: a run of an
        earlier launch for the processes to take up (`dsim up --resume`), passed on as $DSIM_RESUME."""
        self.cfg = cfg
        self.fork = fork
        self.server: ForkServer | None = None
        self.host = host
        self.out = out
        self.echo = echo
        self.children = {name: Child(conf) for name, conf in host.processes.items()}
        self.width = max([len(n) for n in self.children] + [6])
        self._stop = threading.Event()
        self._print_lock = threading.Lock()
        self.router: zenoh.Session | None = None
        # this launch, for a restarted process to find what its crashed predecessor left (the optimiser's run)
        self.launch = f"{host.name}-{os.getpid()}-{time.time_ns()}"
        self.resume = resume

    def say(self, who: str, line: str) -> None:
        with self._print_lock:
            self.out.write(f"[{who:<{self.width}}] {line}\n")
            self.out.flush()

    def _pump(self, name: str, stream: IO[bytes]) -> None:
        for raw in iter(stream.readline, b""):
            if self.echo:
                self.say(name, raw.decode(errors="replace").rstrip("\n"))
        stream.close()

    @staticmethod
    def _env() -> dict[str, str]:
        # one BLAS thread per process: processes are many and cores few, and a second thread of a small
        # product only waits for the first (p95 of 150 RBF evaluations: 0.45 ms with one, 6-24 ms with two)
        return {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", **os.environ,
                "PYTHONUNBUFFERED": "1"}

    def _start_server(self) -> None:
        modules = sorted({m for c in self.children.values()
                          for m in (c.conf.cls.__module__, c.conf.cls.driver_module_name(c.conf.driver))})
        try:
            self.server = ForkServer(str(self.cfg.path), modules, self._env())
        except (RuntimeError, OSError) as exc:
            self.say("dsim", f"{exc}: each process starts as a new interpreter")

    def _start(self, child: Child) -> None:
        conf = child.conf
        env = {**self._env(), "DSIM_LAUNCH": self.launch, "DSIM_RESTART": str(child.restarts),
               **({"DSIM_RESUME": self.resume} if self.resume else {})}
        child.popen = None
        if self.server is not None:
            try:
                child.popen = self.server.spawn(conf.name, env)
            except (RuntimeError, OSError) as exc:
                self.say("dsim", f"{exc}: each process starts as a new interpreter from now on")
                self.server = None
        if child.popen is None:
            child.popen = subprocess.Popen([sys.executable, "-u", "-m", "dsim.run", str(self.cfg.path), conf.name],
                                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                           start_new_session=True)
        child.started = time.monotonic()
        t = threading.Thread(target=self._pump, args=(conf.name, child.popen.stdout), daemon=True)
        t.start()
        child.pumps = [t]
        self.say("dsim", f"started {conf.name} (pid {child.popen.pid}, {conf.module}, driver {conf.driver})")

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> int:
        """Run until Ctrl-C, SIGTERM, the job process ending, or every process having given up."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self._stop.set())
        try:
            self.router = zenoh.open(zenoh_config(self.cfg.router_settings(self.host)))
        except zenoh.ZError as exc:
            raise LaunchError(f"cannot start the router of host {self.host.name} on {self.host.router} "
                              f"(is another `dsim up` running there?): {str(exc).split(' at /')[0]}") from None
        self.say("dsim", f"session {self.cfg.session}, host {self.host.name}, router {self.host.router}, "
                         f"{len(self.children)} processes")
        code = 0
        try:
            if self.fork:
                self._start_server()
            for child in self.children.values():
                self._start(child)
            code = self._supervise()
        finally:
            self._shutdown()
            if self.server is not None:
                self.server.close()
            self.router.close()
        return code

    def _supervise(self) -> int:
        while not self._stop.wait(0.05):
            now = time.monotonic()
            for child in self.children.values():
                if child.done:
                    continue
                if child.popen is None:
                    if now >= child.next_start:
                        self._start(child)
                    continue
                rc = child.popen.poll()
                if rc is None:
                    continue
                for t in child.pumps:
                    t.join(timeout=1.0)
                name = child.conf.name
                if child.conf.job and rc == 0:
                    self.say("dsim", f"job {name} finished; stopping the session")
                    child.done = True
                    return 0
                if rc == 0:
                    self.say("dsim", f"{name} exited normally")
                    child.done = True
                    continue
                how = f"killed by signal {-rc}" if rc < 0 else f"exited with code {rc}"
                if now - child.started >= STABLE_S:
                    child.restarts = 0  # a new incident, not a crash loop
                if child.restarts >= child.conf.restart_max:
                    self.say("dsim", f"{name} {how}; gave up after {child.restarts} restarts")
                    child.done = True
                    if child.conf.job:
                        return 1
                    continue
                delay = child.conf.restart_backoff_s * (2 ** child.restarts)
                child.restarts += 1
                child.popen = None
                child.next_start = now + delay
                self.say("dsim", f"{name} {how}; restart {child.restarts}/{child.conf.restart_max} in {delay:.2f} s")
            if all(c.done for c in self.children.values()):
                self.say("dsim", "no process left running")
                return 1
        return 0

    def _shutdown(self) -> None:
        running = [c for c in self.children.values() if c.popen is not None and c.popen.poll() is None]
        for c in running:
            c.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for c in running:
            try:
                c.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.say("dsim", f"{c.conf.name} ignored SIGTERM for {STOP_GRACE_S:.0f} s; killing it")
                c.popen.kill()
                c.popen.wait()
        for c in running:
            for t in c.pumps:
                t.join(timeout=1.0)
        if running:
            self.say("dsim", f"stopped {', '.join(c.conf.name for c in running)}")
