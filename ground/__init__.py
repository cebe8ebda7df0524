"""rhcflight: the ground station (commands, recording, figures, launchers) and rhc-sim."""

import json
import os
import sys

__all__ = ["console_script", "last_json", "rerun_env"]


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
