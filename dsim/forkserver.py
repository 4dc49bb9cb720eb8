"""A fork server for `dsim up`: one process that has imported dsim and every module of the host's processes
forks each process of the host, so that a process starts, and restarts after a crash, in a fraction of a
second instead of importing numpy, scipy and zenoh again (2-4 s on a loaded 2-core machine).

The launcher talks to it over a Unix socket pair (SOCK_SEQPACKET, one JSON message a packet):
  launcher -> server  {"spawn": process, "env": {...}} with the write end of the child's output pipe (SCM_RIGHTS)
  server -> launcher  {"ready": true} once, then {"pid": n} for each spawn and {"exit": n, "code": rc} as each
                      child ends (rc as subprocess reports it: negative for a signal)
The server is single-threaded (a fork from a threaded process may copy a held lock): it waits on the
socket and on SIGCHLD's wake-up fd. It stops when the launcher closes the socket.
"""

from __future__ import annotations

import importlib
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import traceback
from typing import IO, Any

READY_TIMEOUT_S = 120.0  # importing everything on a busy machine
MAX_MSG = 1 << 16


def _send(sock: socket.socket, msg: dict[str, Any], fds: list[int] | None = None) -> None:
    data = json.dumps(msg).encode()
    if fds:
        socket.send_fds(sock, [data], fds)
    else:
        sock.send(data)


# ---------------------------------------------------------------- the server (its own process)
def _child(hosts: str, name: str, env: dict[str, str], out: int) -> None:
    """In the forked child: become the process `name`, as `python -m dsim.run hosts name` would; never returns."""
    code = 1
    try:
        for sig in (signal.SIGCHLD, signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_DFL)
        signal.set_wakeup_fd(-1)
        os.setsid()
        os.dup2(out, 1)
        os.dup2(out, 2)
        os.close(out)
        os.environ.clear()
        os.environ.update(env)
        from . import run
        sys.argv = ["dsim.run", hosts, name]
        code = run.main([hosts, name])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - whatever happens, report it and exit
        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def serve(fd: int, hosts: str, modules: list[str]) -> int:
    sock = socket.socket(fileno=fd)
    for module in modules:  # an import that fails here fails again in the child, which reports it
        try:
            importlib.import_module(module)
        except Exception:  # noqa: BLE001
            pass
    from . import run  # noqa: F401 - imported before any fork, with everything it needs

    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    os.set_blocking(wake_r, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # the wake-up fd does the work
    for sig in (signal.SIGINT, signal.SIGTERM):  # the launcher stops us by closing the socket
        signal.signal(sig, signal.SIG_IGN)
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    _send(sock, {"ready": True})
    while True:
        for key, _ in sel.select():
            if key.fileobj is sock:
                data, fds, _, _ = socket.recv_fds(sock, MAX_MSG, 1)
                if not data:
                    return 0  # the launcher is gone
                msg = json.loads(data)
                pid = os.fork()
                if pid == 0:
                    sel.close()
                    sock.close()
                    os.close(wake_r)
                    os.close(wake_w)
                    _child(hosts, msg["spawn"], msg["env"], fds[0])
                os.close(fds[0])
                _send(sock, {"pid": pid})
            else:
                try:
                    os.read(wake_r, 512)
                except BlockingIOError:
                    pass
        while True:  # reap every child that ended
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            _send(sock, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})


# ---------------------------------------------------------------- the launcher's side
class Forked:
    """A child of the fork server, with the part of subprocess.Popen's interface the launcher uses."""

    def __init__(self, server: ForkServer, pid: int, stdout: IO[bytes]) -> None:
        self.server, self.pid, self.stdout = server, pid, stdout
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.server.exit_code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.server.wait_exit(self.pid, timeout) is None:
            raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
        return self.poll()

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """Starts the fork server for the host's processes and spawns them through it."""

    def __init__(self, hosts: str, modules: list[str], env: dict[str, str]) -> None:
        self.sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.proc = subprocess.Popen([sys.executable, "-u", "-m", "dsim.forkserver", str(theirs.fileno()), hosts,
                                      *modules], pass_fds=[theirs.fileno()], env=env, start_new_session=True)
        theirs.close()
        self._cond = threading.Condition()
        self._pids: list[int] = []
        self._exits: dict[int, int] = {}
        self._spawn_lock = threading.Lock()
        self.sock.settimeout(READY_TIMEOUT_S)
        try:
            ready = json.loads(self.sock.recv(MAX_MSG) or b"{}")
        except (TimeoutError, OSError, ValueError):
            ready = {}
        if not ready.get("ready"):
            self.close()
            raise RuntimeError("the fork server did not start")
        self.sock.settimeout(None)
        self._reader = threading.Thread(target=self._read, name="dsim-forkserver", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = self.sock.recv(MAX_MSG)
            except OSError:
                data = b""
            with self._cond:
                if not data:
                    self._pids.append(-1)  # no more answers: wake a spawn that waits
                    self._cond.notify_all()
                    return
                msg = json.loads(data)
                if "pid" in msg:
                    self._pids.append(msg["pid"])
                else:
                    self._exits[msg["exit"]] = msg["code"]
                self._cond.notify_all()

    def spawn(self, process: str, env: dict[str, str]) -> Forked:
        r, w = os.pipe()
        with self._spawn_lock:
            try:
                _send(self.sock, {"spawn": process, "env": env}, [w])
            finally:
                os.close(w)
            with self._cond:
                self._cond.wait_for(lambda: self._pids, timeout=10.0)
                pid = self._pids.pop(0) if self._pids else -1
        if pid <= 0:
            os.close(r)
            raise RuntimeError(f"the fork server did not start {process}")
        return Forked(self, pid, os.fdopen(r, "rb"))

    def exit_code(self, pid: int) -> int | None:
        with self._cond:
            return self._exits.get(pid)

    def wait_exit(self, pid: int, timeout: float | None) -> int | None:
        with self._cond:
            self._cond.wait_for(lambda: pid in self._exits, timeout)
            return self._exits.get(pid)

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)  # the server and the reader see the end
        except OSError:
            pass
        self.sock.close()
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


if __name__ == "__main__":
    sys.exit(serve(int(sys.argv[1]), sys.argv[2], sys.argv[3:]))
