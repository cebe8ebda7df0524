"""Starting the project's processes, waiting until they are ready, stopping them by PID.

The one launcher of the demo, the fleet, the soak run, the benchmarks and the tests. Each
:class:`Process` drains its stdout and stderr on threads of its own (a chatty child never blocks
on a full pipe), so that :meth:`Process.wait_for` can wait for a ready line with a deadline while
checking that the child is still alive. A :class:`Launcher` is a context manager: every process
it started and that is still running when it closes is killed by its PID.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import threading
import time
from pathlib import Path

from . import console_script, last_json

__all__ = ["flight_key", "gcs_key", "write_private", "LaunchError", "Process", "Launcher"]


class LaunchError(RuntimeError):
    """A process exited, or did not say it was ready, in time; the message has its last words."""


class Process:
    """One started console script (see :meth:`Launcher.start`)."""

    def __init__(self, name: str, argv: list[str], env: dict | None = None):
        self.name = name
        self.popen = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.pid = self.popen.pid
        self._out: list[str] = []
        self._err: list[str] = []
        self._cond = threading.Condition()
        self._readers = [threading.Thread(target=self._drain, args=(f, buf), daemon=True)
                         for f, buf in ((self.popen.stdout, self._out), (self.popen.stderr, self._err))]
        for r in self._readers:
            r.start()

    def _drain(self, f, buf: list[str]) -> None:
        for line in f:
            with self._cond:
                buf.append(line)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    # the subprocess.Popen calls the callers use
    def poll(self):
        return self.popen.poll()

    def wait(self, timeout: float | None = None) -> int:
        return self.popen.wait(timeout=timeout)

    def send_signal(self, sig: int) -> None:
        self.popen.send_signal(sig)

    @property
    def returncode(self):
        return self.popen.returncode

    @property
    def stdout_text(self) -> str:
        with self._cond:
            return "".join(self._out)

    @property
    def stderr_text(self) -> str:
        with self._cond:
            return "".join(self._err)

    def wait_for(self, text: str, timeout: float = 30.0) -> str:
        """The first stderr line containing ``text``; :class:`LaunchError` if the process exits or
        the deadline passes first."""
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                for line in self._err[seen:]:
                    if text in line:
                        return line
                seen = len(self._err)
                if self.popen.poll() is not None and not any(r.is_alive() for r in self._readers):
                    raise LaunchError(f"{self.name} exited with {self.popen.returncode} before "
                                      f"{text!r}: {''.join(self._err)[-500:]}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LaunchError(f"{self.name} did not say {text!r} within {timeout:g} s: "
                                      f"{''.join(self._err)[-500:]}")
                self._cond.wait(min(left, 0.1))

    def finish(self, timeout: float = 120.0) -> tuple[int, str, str]:
        """Wait for the process to exit (killed by its PID after ``timeout``): ``(rc, stdout, stderr)``."""
        try:
            rc = self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise LaunchError(f"{self.name} did not exit within {timeout:g} s; killed: "
                              f"{self.stderr_text[-500:]}") from None
        for r in self._readers:
            r.join(timeout=10)
        return rc, self.stdout_text, self.stderr_text

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 120.0) -> tuple[int, str, str]:
        """Send ``sig`` (SIGTERM: a clean stop with the summary printed) and :meth:`finish`."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        return self.finish(timeout)

    def summary(self) -> dict:
        """The JSON summary the process printed last (after it exited)."""
        return last_json(self.stdout_text)

    def kill(self) -> None:
        """SIGKILL by PID if it still runs, and reap it."""
        if self.popen.poll() is None:
            os.kill(self.pid, signal.SIGKILL)
            self.popen.wait(timeout=10)

    def close(self) -> None:
        self.kill()
        for r in self._readers:
            r.join(timeout=10)
        for f in (self.popen.stdout, self.popen.stderr):
            if f:
                f.close()


def write_private(path, text: str) -> Path:
    """A new file only this user may read (0600, created so: never readable in between); an
    existing file is an error, not overwritten."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    return path


def flight_key(directory) -> Path:
    """A fresh random MAVLink signing key for one flight, in a file only this user may read
    (0600): ``rhc-ground demo`` and ``fleet`` sign the sim links of the stacks they launch with it."""
    # 64 hex characters: 32 bytes, as --signing-key reads them
    return write_private(Path(directory) / "signing.key", secrets.token_hex(32))


def gcs_key(directory) -> tuple[Path, str]:
    """A fresh ground-station signing key for one flight: ``(the 0600 key file, its passphrase)``.
    The key is ``sha256(passphrase)``, which is what MAVProxy's ``signing key PASSPHRASE`` signs
    with, so the operator types the passphrase and the autopilot reads the file."""
    import hashlib

    passphrase = secrets.token_hex(16)
    key = hashlib.sha256(passphrase.encode("ascii")).hexdigest()
    return write_private(Path(directory) / "gcs.key", key), passphrase


class Launcher:
    """Starts console scripts of this environment; on close, every one still running is killed."""

    def __init__(self, env: dict | None = None):
        self.env = env
        self.procs: dict[str, Process] = {}

    def start(self, script: str, *args: str, name: str | None = None) -> Process:
        return self.start_argv(name or script, [console_script(script), *args])

    def start_argv(self, name: str, argv: list[str]) -> Process:
        """Any command (another host's prefix first, ``ip netns exec NS ...``), ended as the rest."""
        if name in self.procs:
            name = f"{name}#{len(self.procs)}"
        p = Process(name, list(argv), env=self.env)
        self.procs[name] = p
        return p

    def first_exited(self) -> Process | None:
        """A started process that has exited, if any (for loops that must notice a crash)."""
        return next((p for p in self.procs.values() if p.poll() is not None), None)

    def close(self) -> None:
        for p in self.procs.values():
            p.close()

    def __enter__(self) -> "Launcher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
