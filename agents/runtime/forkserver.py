"""Agents forked from one interpreter that has imported what they run, instead of each starting afresh.

A fresh agent spends 0.3 s of CPU importing numpy, zenoh, msgspec and mcap; 90 of them on two cores
took 17 s to start. The fork server is one process, exec'd fresh by the spawner (so it holds no Zenoh
runtime and no threads, which a fork cannot carry), that imports the agent's code once and forks an
agent for each request. Each agent is still an independent process with its own session, pipe, log,
process group and recording; the server only forks and reaps them, and reports how they ended.

The spawner talks to it over a Unix socket: a request is one JSON line (what the process runs, an
agent or one of the hub's routers, with the arguments its entry point takes; its command line,
which ps shows; extra environment) with its stdout and stderr as file descriptors; the server answers
{"pid": ...} for it, and {"exit": pid, "code": ...} (negative: the signal) when a child ends. When
the spawner goes (its end of the socket closes; killed, it leaves its agents), the server stops what
is left as the spawner would have (SIGTERM, SIGKILL after STOP_WITHIN_S), and ends.
"""

from __future__ import annotations

import importlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

from geomav.errors import EXIT_INPUT, InputError
from geomav.runtime.spawned import SPAWNER_ENV

ENTRIES = {"agent": "geomav.runtime.process:agent", "router": "geomav.runtime.routers:serve"}  # what a child runs

REQUEST_BYTES = 64 * 1024
SERVER_FD_ENV = "GEOMAV_FORKSERVER_FD"
START_TIMEOUT_S = 30.0  # for the server to import and answer its first request
STOP_WITHIN_S = 4.0  # what agents left by a dead spawner have to end their recordings (theirs: 3 s)
TITLE_ROOM = 4096  # bytes of the server's command line an agent's own is written over (see _retitle)


def _code(status: int) -> int:
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


def _retitle(argv: list[str]) -> None:
    """Show the agent's own command line in ps and pgrep (the fork's is the server's): written over
    the server's, which was started with room to spare; nothing if the kernel does not let it."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (fields 48 and 49)
        title = "\0".join([sys.executable, "-m", "geomav.cli", *argv]).encode()[:end - start - 1]
        with open("/proc/self/mem", "r+b", buffering=0) as mem:
            mem.seek(start)
            mem.write(title.ljust(end - start, b"\0"))
    except (OSError, ValueError, IndexError):
        pass


def _child(request: dict, env: dict[str, str], stdout: int, stderr: int, sock: socket.socket) -> None:
    """In the forked agent: its own session, standard streams and title, then its flight; never returns."""
    code = 1
    try:
        os.setsid()
        _retitle(request["argv"])
        sock.close()
        devnull = os.open(os.devnull, os.O_RDONLY)
        for fd, target in ((devnull, 0), (stdout, 1), (stderr, 2)):
            os.dup2(fd, target)
            os.close(fd)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        os.environ.update(env)
        module, _, function = ENTRIES[request["entry"]].partition(":")
        code = getattr(importlib.import_module(module), function)(**request["arguments"])
    except InputError as exc:  # as the agent verb says it
        print(f"geomav: error: {exc}", file=sys.stderr)
        code = EXIT_INPUT
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # the agent's own errors are its to report; this is a failure to start it
        import traceback

        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def serve(sock: socket.socket) -> None:
    """Fork an agent per request until the spawner closes the socket; then kill and reap the rest."""
    import geomav.runtime.process  # noqa: F401  (what every agent runs, imported once, before the first fork)
    from geomav.bus.records import SCHEMA_NAMES, schema_of

    for record_type in SCHEMA_NAMES:  # and the schemas every recording registers: 50 ms an agent, made once
        schema_of(record_type)

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the spawner stops the agents; a Ctrl-C is its to handle
    children: set[int] = set()
    buffer = b""
    fds: list[int] = []
    while True:
        readable, _, _ = select.select([sock], [], [], 0.05)
        while children:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if not pid:
                break
            children.discard(pid)
            sock.sendall(json.dumps({"exit": pid, "code": _code(status)}).encode() + b"\n")
        if not readable:
            continue
        data, more, _, _ = socket.recv_fds(sock, REQUEST_BYTES, 2)
        if not data:
            break
        buffer, fds = buffer + data, fds + more
        while b"\n" in buffer and len(fds) >= 2:
            line, buffer = buffer.split(b"\n", 1)
            request = json.loads(line)
            env = {**request["env"], SPAWNER_ENV: str(os.getpid())}  # the agent's parent: this server
            (stdout, stderr), fds = fds[:2], fds[2:]
            pid = os.fork()
            if pid == 0:
                _child(request, env, stdout, stderr, sock)
            os.close(stdout)
            os.close(stderr)
            children.add(pid)
            sock.sendall(json.dumps({"pid": pid}).encode() + b"\n")
    _end(children)


def _end(children: set[int]) -> None:
    """The spawner is gone (killed, say): stop what is left as it would have, SIGTERM (a paused one
    woken first) so that each agent ends its recording, then SIGKILL after a bound; reap all."""
    for pid in children:
        for sig in (signal.SIGCONT, signal.SIGTERM):
            os.kill(pid, sig)
    end = time.monotonic() + STOP_WITHIN_S
    while children and time.monotonic() < end:
        pid, _ = os.waitpid(-1, os.WNOHANG)
        if pid:
            children.discard(pid)
        else:
            time.sleep(0.05)
    for pid in children:
        os.kill(pid, signal.SIGKILL)
    for pid in children:
        os.waitpid(pid, 0)


class Forked:
    """An agent the server forked, as the spawner handles it: the part of subprocess.Popen it uses."""

    def __init__(self, server: "ForkServer", pid: int, stdout: IO[bytes]) -> None:
        self.server, self.pid, self.stdout = server, pid, stdout
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.server.collect(0.0)
            self.returncode = self.server.codes.get(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(f"agent {self.pid}", timeout or 0.0)
            if not self.server.collect(0.5 if left is None else min(0.5, left)):  # the server is gone
                self.returncode = self.server.codes.setdefault(self.pid, -signal.SIGKILL)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:  # not reaped: the pid is still this agent's
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The spawner's end: start the server, fork agents through it, close it (which ends the rest)."""

    def __init__(self, log: Path) -> None:
        self.log = log
        self.sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        with open(log, "wb") as err:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "geomav.runtime.forkserver", " " * TITLE_ROOM], stdin=subprocess.DEVNULL,
                stdout=err, stderr=err, pass_fds=[theirs.fileno()], start_new_session=True,
                # one BLAS thread: a fork carries none, and an agent's fits are small
                env={**os.environ, SERVER_FD_ENV: str(theirs.fileno()), "OPENBLAS_NUM_THREADS": "1"})
        theirs.close()
        self.codes: dict[int, int] = {}
        self._pids: list[int] = []
        self._buffer = b""
        self._alive = True

    def collect(self, timeout: float) -> bool:
        """Read what the server said within timeout; False once it is gone."""
        if not self._alive:
            return False
        readable, _, _ = select.select([self.sock], [], [], timeout)
        if readable:
            data = self.sock.recv(REQUEST_BYTES)
            if not data:
                self._alive = False
                return False
            *lines, self._buffer = (self._buffer + data).split(b"\n")
            for line in lines:
                said = json.loads(line)
                if "pid" in said:
                    self._pids.append(said["pid"])
                else:
                    self.codes[said["exit"]] = said["code"]
        return True

    def fork(self, entry: str, arguments: dict[str, object], argv: list[str], env: dict[str, str],
             stderr: IO[bytes]) -> Forked:
        """A process running entry (see ENTRIES) on its arguments (argv: the same as a command line,
        for ps) with env added, its stderr to the file given; OSError if the server cannot start it."""
        r, w = os.pipe()
        try:
            request = json.dumps({"entry": entry, "arguments": arguments, "argv": argv, "env": env}).encode() + b"\n"
            socket.send_fds(self.sock, [request], [w, stderr.fileno()])
        except OSError:
            os.close(r)
            raise
        finally:
            os.close(w)
        end = time.monotonic() + START_TIMEOUT_S
        while not self._pids:
            if time.monotonic() > end or not self.collect(min(0.5, max(0.0, end - time.monotonic()))):
                os.close(r)
                raise OSError(f"the fork server did not start an agent (see {self.log})")
        stdout = os.fdopen(r, "rb")
        os.set_blocking(r, False)
        return Forked(self, self._pids.pop(0), stdout)

    def close(self) -> None:
        """Close the socket (the server kills what it still has) and reap the server, bounded."""
        self.sock.close()
        self._alive = False
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


if __name__ == "__main__":
    serve(socket.socket(fileno=int(os.environ.pop(SERVER_FD_ENV))))
