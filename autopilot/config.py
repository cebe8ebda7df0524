"""The autopilot's typed configuration: built once from the command line, frozen, checked once.

Pure (no sockets, no clock). ``autopilot.app`` builds an :class:`AutopilotConfig` from argparse's
namespace with :func:`autopilot_config`; every part of the process (the controller tick, the
ground-station handler, the Zenoh command handler, the loops) is built from its own piece of it,
so each can be built in a unit test without a command line or a socket.
"""

from __future__ import annotations

import dataclasses
import functools
import ipaddress
import math
from dataclasses import dataclass

from rhcflight.common.defaults import DEFAULT_HOME, DEFAULT_SPIN_S
from rhcflight.common.reference import check_alignment_gain
from rhcflight.common.scenario import ControllerSettings, ScenarioSpec

__all__ = ["DEFAULT_HOME", "FlightConfig", "GcsConfig", "ZenohConfig", "LinkConfig", "AutopilotConfig", "autopilot_config"]


@dataclass(frozen=True)
class FlightConfig:
    """What the controller tick runs with.

    Attributes
    ----------
    spec : ScenarioSpec
        The scenario (circle, duration) and the controller settings as given.
    settings : ControllerSettings
        The settings flown: ``spec.settings`` with the QP time budget resolved (real time: half a
        wall-clock tick unless given, so a solve never eats the whole tick).
    realtime : bool
        Real time decides the SITL's tick from several state spacings (a lost state doubles one);
        lockstep from the first.
    start_armed : bool
    duration_given : bool
        ``--duration`` was given: the process ends after the flight's last tick.
    neighbours : tuple of str
        Vehicle ids whose reference phases this vehicle aligns with (eq. 16); empty: no alignment.
    align_gain : float
        Phase rate per unit of the bounded alignment law, rad/s.
    speed : float
        Real-time factor (simulated s per wall s).
    compensator : Compensator or None
        The dynamic compensator flown (``settings.compensator``'s file, read once at start), or
        None (docs/compensators.md).
    """

    spec: ScenarioSpec
    settings: ControllerSettings
    realtime: bool = False
    start_armed: bool = True
    duration_given: bool = False
    neighbours: tuple[str, ...] = ()
    align_gain: float = 0.05
    speed: float = 1.0
    compensator: object = None

    def __post_init__(self) -> None:
        if self.neighbours:
            check_alignment_gain(self.spec.scenario.circle, self.align_gain, len(self.neighbours))

    @classmethod
    def of(cls, spec: ScenarioSpec, **kw) -> "FlightConfig":
        """A lockstep flight of ``spec`` as given (the unit tests' way in)."""
        return cls(spec=spec, settings=spec.settings, **kw)

    @property
    def tick_s(self) -> float:
        return self.settings.tick_s

    @functools.cached_property  # (read every loop of the lockstep: ~1 us each)
    def last_tick_t(self) -> float:
        """Simulated time of the flight's last tick, s."""
        tick = self.tick_s
        return (round(self.spec.scenario.duration_s / tick) - 1) * tick


@dataclass(frozen=True)
class GcsConfig:
    """The ground-station ports: the system id, whether commands must be signed, and the home
    (lat, lon in degrees, alt in m) the local frame's origin stands at."""

    sysid: int
    require_signing: bool = False
    home: tuple[float, float, float] = DEFAULT_HOME

    def __post_init__(self) -> None:
        lat, lon, alt = self.home
        if not (all(math.isfinite(v) for v in self.home) and -90 < lat < 90 and -180 <= lon <= 180
                and -1000 <= alt <= 10000):
            raise ValueError(f"--home {lat:g},{lon:g},{alt:g} must be a latitude in (-90, 90), a longitude in "
                             f"[-180, 180] degrees and an altitude in [-1000, 10000] m")


@dataclass(frozen=True)
class ZenohConfig:
    """The autopilot's Zenoh session (``None`` in :class:`AutopilotConfig` when ``--no-zenoh``)."""

    vehicle: str
    mode: str = "peer"
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    config_file: str | None = None
    #: publish the telemetry sample every this many ticks (``--telemetry-hz``; 1: every tick)
    telemetry_every: int = 1

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"--zenoh-mode {self.mode!r} must be peer, client or router")
        if self.telemetry_every < 1:
            raise ValueError(f"telemetry_every={self.telemetry_every} must be >= 1 tick")


def telemetry_every(hz: float | None, tick_s: float) -> int:
    """Ticks between telemetry samples for ``--telemetry-hz HZ`` (None: every tick). The rate must
    be positive and at most the tick rate; it is rounded to a whole number of ticks."""
    if hz is None:
        return 1
    rate = 1.0 / tick_s
    if not (math.isfinite(hz) and 0.0 < hz <= rate + 1e-9):
        raise ValueError(f"--telemetry-hz {hz:g} must lie in (0, {rate:g}] Hz (the tick rate)")
    return max(1, round(rate / hz))


@dataclass(frozen=True)
class LinkConfig:
    """The sim link: instance (ports and ids), busy-wait, telemetry log, signing key, and how long
    a lockstep SITL may stay silent once flying (wall s); the GCS and API links' log."""

    instance: int = 0
    spin_s: float = DEFAULT_SPIN_S
    tlog: str | None = None
    signing_key: bytes | None = None
    speed: float = 1.0
    link_timeout_s: float = 30.0
    gcs_tlog: str | None = None
    gcs_signing_key: bytes | None = None
    #: where the ground station listens: ``--gcs-host`` (IPv4) and ``--gcs-port`` (None: 14550 + i)
    gcs_host: str = "127.0.0.1"
    gcs_port: int | None = None
    #: the SITL's host: ``--sitl-host`` (IPv4; the sim link hears only it)
    sitl_host: str = "127.0.0.1"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.link_timeout_s) and 0.1 <= self.link_timeout_s <= 3600.0):
            raise ValueError(f"--link-timeout {self.link_timeout_s:g} s must lie in [0.1, 3600] s")
        try:
            ok = ipaddress.ip_address(self.gcs_host).version == 4
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"--gcs-host {self.gcs_host!r} must be an IPv4 address (e.g. 192.168.1.10)")
        if self.gcs_port is not None and not 1024 <= self.gcs_port <= 65535:
            raise ValueError(f"--gcs-port {self.gcs_port} must lie in [1024, 65535]")

    @property
    def gcs_loopback(self) -> bool:
        """The ground station on this host: the links bind loopback only (else every interface)."""
        return ipaddress.ip_address(self.gcs_host).is_loopback


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything ``rhc-autopilot`` runs with."""

    flight: FlightConfig
    gcs: GcsConfig
    link: LinkConfig
    zenoh: ZenohConfig | None
    json: bool = False

    def __post_init__(self) -> None:
        if self.gcs.require_signing and self.link.signing_key is None and self.link.gcs_signing_key is None:
            raise ValueError("--gcs-require-signing needs --gcs-signing-key or --signing-key")
        if self.flight.neighbours and self.zenoh is None:
            raise ValueError("--align-neighbours needs Zenoh (drop --no-zenoh)")


def autopilot_config(args, spec: ScenarioSpec, *, sysid: int, default_listen: str) -> AutopilotConfig:
    """The config from argparse's namespace (``check_process_options`` already applied) and the
    resolved spec. Raises ValueError naming the option and its limit.

    ``sysid`` and ``default_listen`` come from the link and bus contracts (the instance's system id
    and Zenoh endpoint), so this module stays free of them.
    """
    st = spec.settings
    compensator = None
    if st.compensator is not None:
        from .compensator import load_compensator  # the file read once, here at start

        if spec.scenario.mission:
            raise ValueError("a compensator's vehicle flies no mission yet (each leg's circle would need its cost "
                             "synthesized in flight): drop --mission or the compensator")
        compensator = load_compensator(st.compensator)
    budget = args.time_budget
    if budget is not None and not (math.isfinite(budget) and 0.0 < budget <= 1.0):
        raise ValueError(f"--time-budget {budget} s must lie in (0, 1] s")
    if args.realtime and st.controller == "rhc" and st.time_budget_s is None:
        # a solve may not eat the whole tick: over half of it, fly the fallback instead
        st = dataclasses.replace(st, time_budget_s=budget or 0.5 * st.tick_s / args.speed)
    elif budget is not None:
        st = dataclasses.replace(st, time_budget_s=budget)
    neighbours = tuple(v for v in (args.align_neighbours or "").split(",") if v)
    zenoh = None
    if args.no_zenoh and args.telemetry_hz is not None:
        raise ValueError("--telemetry-hz sets the Zenoh telemetry rate: it means nothing with --no-zenoh")
    if not args.no_zenoh:
        listen = args.zenoh_listen if args.zenoh_listen is not None else (
            None if args.zenoh_config else [default_listen])
        zenoh = ZenohConfig(vehicle=args.vehicle if args.vehicle is not None else str(args.instance),
                            mode=args.zenoh_mode, listen=tuple(listen) if listen is not None else None,
                            connect=tuple(args.zenoh_connect) if args.zenoh_connect else None,
                            config_file=args.zenoh_config,
                            telemetry_every=telemetry_every(args.telemetry_hz, st.tick_s))
    return AutopilotConfig(
        flight=FlightConfig(spec=spec, settings=st, realtime=args.realtime, start_armed=not args.start_disarmed,
                            duration_given=args.duration is not None, neighbours=neighbours,
                            align_gain=args.align_gain, speed=args.speed, compensator=compensator),
        gcs=GcsConfig(sysid=sysid, require_signing=args.gcs_require_signing,
                      home=tuple(args.home) if args.home is not None else DEFAULT_HOME),
        link=LinkConfig(instance=args.instance, spin_s=args.spin, tlog=args.tlog,
                        signing_key=args.signing_key_bytes, speed=args.speed, link_timeout_s=args.link_timeout,
                        gcs_tlog=args.gcs_tlog, gcs_signing_key=getattr(args, "gcs_signing_key_bytes", None),
                        gcs_host=args.gcs_host, gcs_port=args.gcs_port, sitl_host=args.sitl_host),
        zenoh=zenoh, json=args.json)
