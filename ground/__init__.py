"""rhcflight: the ground station (commands, recording, figures, launchers) and rhc-sim."""

import json
import os
import sys

__all__ = ["console_script", "last_json", "rerun_env", "rerun_binary"]


def console_script(name: str) -> str:
    """Path of one of this environment's console scripts (rhc-sitl, rhc-autopilot, rerun, ...)."""
    return os.path.join(os.path.dirname(sys.executable), name)


def last_json(text: str) -> dict:
    """The last JSON object line a process printed (its summary)."""
    lines = [ln for ln in text.strip().splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError("the process printed no JSON summary")
    return json.loads(lines[-1])


def rerun_env() -> dict:
    """The environment for the ``rerun`` CLI: it sends usage analytics unless it sees CI set, and
    this project talks to loopback only."""
    return {**os.environ, "CI": "1"}


def rerun_binary() -> str:
    """The ``rerun`` binary itself (rerun-sdk's ``rerun_cli``), for a process that must be ended by
    its PID: the ``rerun`` console script is a Python wrapper that runs it as a child, which a
    signal to the wrapper leaves running (a web viewer still serving after the recorder quit)."""
    import rerun_cli

    return os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
