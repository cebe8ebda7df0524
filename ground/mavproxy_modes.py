"""A MAVProxy module that learns a vehicle's modes from MAVLink's standard-modes messages.

MAVProxy 1.8 names modes only from its own tables for ArduPilot's and PX4's vehicle types, so for
any other autopilot ``mode`` says "No mode mapping available". This module asks the vehicle for
its AVAILABLE_MODES (MAV_CMD_REQUEST_MESSAGE, param2 = 0: all of them) and gives MAVProxy the
table it sends, so ``mode`` lists the vehicle's modes, ``mode LQR_CIRCLE`` switches by
MAV_CMD_DO_SET_MODE, and the prompt shows the mode's name. Nothing about rhcflight is written
here: the names and numbers are the vehicle's own.

Use (the standard-modes messages are in MAVLink's development dialect)::

    mavproxy.py --master=udpin:127.0.0.1:14550 --dialect=development \\
        --load-module=rhcflight.ground.mavproxy_modes

It also mends MAVProxy's `signing` commands for this dialect (their RADIO id, below) and says
when signing is on and the vehicle's packets fail it (a wrong key, a vehicle that does not sign),
which MAVProxy drops silently.

Runs inside MAVProxy's process only (it imports MAVProxy; nothing else in rhcflight imports it).
"""

from __future__ import annotations

import time

from MAVProxy.modules.lib import mp_module
from pymavlink import mavutil

#: Seconds between requests while the table is incomplete.
RETRY_S = 2.0

# MAVProxy 1.8's signing module lets RADIO and RADIO_STATUS through unsigned by their ids, and the
# development dialect has no RADIO (ArduPilot's, 166): `signing key` crashed MAVProxy's receive
# loop (AttributeError) and it hung. The id named, nothing else changes (no one sends RADIO here).
if not hasattr(mavutil.mavlink, "MAVLINK_MSG_ID_RADIO"):
    mavutil.mavlink.MAVLINK_MSG_ID_RADIO = 166


class StandardModes(mp_module.MPModule):
    def __init__(self, mpstate):
        super().__init__(mpstate, "mavproxy_modes", "modes from AVAILABLE_MODES")
        self.modes: dict[int, str] = {}  # custom_mode -> name
        self.count = None
        self.asked = 0.0
        self.mav_type = None
        self.add_command("modes", self.cmd_modes, "the vehicle's modes (AVAILABLE_MODES)")
        if not hasattr(mavutil.mavlink, "MAVLINK_MSG_ID_AVAILABLE_MODES"):
            print("mavproxy_modes: this dialect has no AVAILABLE_MODES; start MAVProxy with --dialect=development")

    def cmd_modes(self, args):
        if self.count is None or len(self.modes) < self.count:
            print(f"modes: {len(self.modes)} of {self.count if self.count is not None else '?'} received")
        for n, name in sorted(self.modes.items()):
            print(f"  {n}: {name}")

    def _ask(self):
        self.asked = time.monotonic()
        self.master.mav.command_long_send(self.target_system, self.target_component,
                                          mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                          mavutil.mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, 0, 0, 0, 0, 0, 0)

    def mavlink_packet(self, m):
        typ = m.get_type()
        if typ == "HEARTBEAT" and m.get_srcSystem() == self.target_system:
            self.mav_type = m.type
            complete = self.count is not None and len(self.modes) >= self.count
            if not complete and time.monotonic() - self.asked > RETRY_S:
                self._ask()
        elif typ == "AVAILABLE_MODES" and m.get_srcSystem() == self.target_system:
            self.count = m.number_modes
            self.modes[m.custom_mode] = m.mode_name
            if len(self.modes) >= self.count and self.mav_type is not None:
                # MAVProxy's `mode` and its prompt read pymavlink's table for the vehicle's MAV_TYPE
                mavutil.AP_MAV_TYPE_MODE_MAP[self.mav_type] = dict(self.modes)
                print("modes: " + ", ".join(name for _, name in sorted(self.modes.items())))

    def idle_task(self):
        """Say it when signing is on and what the vehicle sends fails it (MAVProxy itself drops
        those packets without a word): a wrong key, or a vehicle that does not sign."""
        sg = self.master.mav.signing
        if sg.secret_key is None:
            self._sig = None
            return
        now = time.monotonic()
        counts = (sg.goodsig_count, sg.badsig_count, sg.reject_count)
        if self._sig is None or now - self._sig[0] >= SIGNING_CHECK_S:
            if self._sig is not None:
                good, bad, rejected = (c - c0 for c, c0 in zip(counts, self._sig[1]))
                state = "ok" if good or not (bad or rejected) else ("bad" if bad else "unsigned")
                if state != self._said:
                    self._said = state
                    if state == "bad":
                        print(f"signing: {bad} packets from the vehicle failed the signature in "
                              f"{SIGNING_CHECK_S:g} s: a wrong key? (`signing key PASSPHRASE` again, or `signing remove`)")
                    elif state == "unsigned":
                        print(f"signing: {rejected} unsigned packets from the vehicle dropped in {SIGNING_CHECK_S:g} s: "
                              "it does not sign (`signing remove`, or start it with --gcs-signing-key)")
            self._sig = (now, counts)

    _sig = None
    _said = "ok"


#: How often the signing check compares the counts (s).
SIGNING_CHECK_S = 2.0


def init(mpstate):
    return StandardModes(mpstate)
