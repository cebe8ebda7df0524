"""Shared helpers: run the project's console scripts as real processes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


def run_script(name: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run a console script of this venv; the child is waited for (and killed on timeout)."""
    exe = BIN / name
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONHASHSEED": "0"})


def summary_of(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture
def sim():
    def _run(*args, timeout=300):
        return summary_of(run_script("rhc-sim", *args, "--json", timeout=timeout))
    return _run
