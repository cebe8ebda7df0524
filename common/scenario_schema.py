"""The scenario TOML schema (pydantic), and its translation into the frozen settings.

Every key of the settings' sections is generated from its knob (:mod:`rhcflight.common.knobs`;
``docs/settings.md`` lists them all). Example (every section and key optional; unknown keys are
errors)::

    name = "wide-circle"
    duration_s = 40.0
    mission = [        # optional (top level: before the first table): circles flown one after another
        {rho = 2.0, turns = 1},                  # docs/missions.md
        {rho = 1.8, xi = -0.6, time_s = 10.0},
        {rho = 2.1},                             # neither turns nor time_s: for good
    ]

    [vehicle]          # overrides of the nominal vehicle (common.vehicle.VehicleParams)
    m = 5.0

    [circle]           # the reference, eq. 19
    rho = 2.0
    xi = 0.7
    beta0 = 0.0

    [initial]          # either a preset of the paper or an explicit polar state
    preset = "example2"          # or: z0 = [1.0, -2.356, 2.232, 0.0, 0.0, 0.0]

    [controller]       # common.settings.ControllerSettings
    controller = "rhc"
    model = "ltv"
    tick_s = 0.02
    horizon_s = 3.0
    dt_pred_s = 0.1
    angle_cost = "wrapped"       # or "continuous"
    update_s = 1.0               # re-plan every 1 s (default: every tick)
    force_continuity = true
    paper = true                 # = continuous + update_s 1.0 + force_continuity

    estimator = "kf"             # or "none"

    [filter]           # common.settings.EstimatorSettings (the Kalman filter)
    bias_rate = 0.02

    [tuning]           # common.settings.RhcTuning (the RHC's numerics)
    max_iter = 60
    hard_solver = "daqp"         # or "none"

    [plant]            # common.settings.PlantSettings (the true vehicle)
    mass_scale = 1.0
    inertia_scale = 1.0
    fan_gain = [1.0, 1.0]        # starboard, port
    disturbance_force_n = [0.0, 0.0]
    disturbance_torque_nm = 0.0

    [sensor]           # common.settings.SensorSettings (what the autopilot measures)
    pos_noise_m = 0.01
    angle_noise_rad = 0.02
    vel_noise = 0.02
    meas_rate_hz = 60.0
    latency_s = 0.03
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator, model_validator

from .mission import legs_from_data
from .reference import reference_circle
from .scenario import Scenario, ScenarioSpec, builtin_scenario
from .settings import (PAPER_RHC, SECTIONS, ControllerSettings, EstimatorSettings, PlantSettings, RhcTuning,
                       SensorSettings, kf_for_sensor)
from .vehicle import MVWT, VehicleParams

__all__ = ["parse_scenario_file", "parse_scenario_dict"]


class _Section(BaseModel):
    # strict: no silent coercion of "2.0" to 2.0; unknown keys are mistakes, not extensions
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    @field_validator("*")
    @classmethod
    def _finite(cls, v):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{v} is not finite")
        if isinstance(v, (list, tuple)):
            for x in v:
                if isinstance(x, float) and not math.isfinite(x):
                    raise ValueError(f"{x} is not finite")
        return v


def _annotation(spec):
    """The pydantic type of a knob's value in a file (its range is the settings' to check)."""
    if spec.choices:
        return Literal[spec.choices]
    if isinstance(spec.size, tuple):
        return list[list[float]]
    if spec.size is not None:
        return Annotated[list[float], Field(min_length=spec.size, max_length=spec.size)]
    return spec.kind


def _section_model(section, **extra):
    """The model of a settings section's table: every knob with ``scenario=True`` optional (absent:
    the default), plus ``extra`` fields."""
    fields = {name: (_annotation(spec) | None, None) for name, spec, _ in section.knobs() if spec.scenario}
    return create_model(f"_{section.name.title()}", __base__=_Section, **fields, **extra)


_BY_NAME = {sec.name: sec for sec in SECTIONS}
_Vehicle = _section_model(_BY_NAME["vehicle"])
_Circle = _section_model(_BY_NAME["circle"])
# paper: the preset of common.settings.PAPER_RHC; explicit keys win
_Controller = _section_model(_BY_NAME["controller"], paper=(bool | None, None))
_Filter = _section_model(_BY_NAME["filter"])
_Tuning = _section_model(_BY_NAME["tuning"])
_Plant = _section_model(_BY_NAME["plant"])
_Sensor = _section_model(_BY_NAME["sensor"])


class _Initial(_Section):
    preset: Literal["example1", "example2"] | None = None
    z0: list[float] | None = Field(default=None, min_length=6, max_length=6)

    @model_validator(mode="after")
    def _one_of(self):
        if (self.preset is None) == (self.z0 is None):
            raise ValueError("give exactly one of 'preset' and 'z0'")
        return self


class _ScenarioFile(_Section):
    name: str | None = None
    duration_s: float = 30.0
    vehicle: _Vehicle = _Vehicle()
    circle: _Circle = _Circle()
    initial: _Initial = _Initial(preset="example2")
    controller: _Controller = _Controller()
    filter: _Filter = _Filter()
    tuning: _Tuning = _Tuning()
    plant: _Plant = _Plant()
    sensor: _Sensor = _Sensor()
    # a mission of circles from the start: [{rho, xi, turns | time_s}, ...] (common.mission.legs_from_data)
    mission: list[dict] | None = None


def _set(section: BaseModel) -> dict:
    """The keys given, lists as tuples (the settings' vectors and matrices are tuples)."""
    def frozen(v):
        return tuple(frozen(x) for x in v) if isinstance(v, list) else v

    return {k: frozen(v) for k, v in section.model_dump().items() if v is not None}


def parse_scenario_dict(data: dict, name: str = "scenario") -> ScenarioSpec:
    """Validate a scenario mapping (a parsed TOML file) and build the frozen settings."""
    try:
        f = _ScenarioFile.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '(top)'}: {e['msg']} (got {e.get('input')!r})"
            for e in exc.errors()
        )
        raise ValueError(f"{name}: {problems}") from None
    try:
        v = _set(f.vehicle)
        params = VehicleParams(**{**MVWT.__dict__, **v}) if v else MVWT
        c = {**{k: d for k, _, d in _BY_NAME["circle"].knobs()}, **_set(f.circle)}
        if f.initial.preset is not None:
            z0 = builtin_scenario(f.initial.preset, params=params, **c).z0
        else:
            z0 = tuple(f.initial.z0)
        circle = reference_circle(c["rho"], c["xi"], c["beta0"], params)
        kw = _set(f.controller)
        if kw.pop("paper", False):
            kw = {**PAPER_RHC, **kw}
        sensor = SensorSettings(**_set(f.sensor))
        settings = ControllerSettings(**kw, kf=EstimatorSettings(**_set(f.filter)), tuning=RhcTuning(**_set(f.tuning)))
        mission = legs_from_data(f.mission, circle.xi) if f.mission is not None else ()
        return ScenarioSpec(
            scenario=Scenario(f.name or name, circle, z0, f.duration_s, mission),
            settings=dataclasses.replace(settings, kf=kf_for_sensor(settings.kf, sensor)),
            plant=PlantSettings(**_set(f.plant)),
            sensor=sensor,
        )
    except ValueError as exc:  # the frozen settings' own checks (they name value and limit)
        raise ValueError(f"{name}: {exc}") from None


def parse_scenario_file(path) -> ScenarioSpec:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"scenario file {str(path)!r}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scenario file {str(path)!r} is not valid TOML: {exc}") from None
    ctl = data.get("controller")
    if isinstance(ctl, dict) and isinstance(ctl.get("compensator"), str):
        for key, want in (("estimator", "none"), ("controller", "rhc")):
            if ctl.get(key, want) != want:
                raise ValueError(f"{path.stem}: controller.compensator is flown by its own RHC and observer: "
                                 f"controller.{key} = {ctl[key]!r} does not apply (it must be {want!r} or absent)")
        comp = Path(ctl["compensator"])  # relative to the scenario file, wherever it is run from
        data = {**data, "controller": {**ctl, "estimator": "none",
                                       "compensator": str(comp if comp.is_absolute() else path.parent / comp)}}
    return parse_scenario_dict(data, name=path.stem)
