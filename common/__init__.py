"""What the SITL, the autopilot and the ground station share: the vehicle model and the reference
circle (``vehicle``, ``reference``), the settings and the command line (``scenario``,
``scenario_schema``, ``options``), the flight summary (``summary``) and the MAVLink link
(``contract``: ports, ids, the message mapping and every encoder; ``transport``: the UDP
endpoint; ``link``: both). It imports nothing of the autopilot's or the SITL's (tests/test_architecture.py).
"""
