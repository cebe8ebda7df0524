"""The scenario TOML schema (pydantic), and its translation into the frozen settings.

Example (every section and key optional except what a flight needs; unknown keys are errors)::

    name = "wide-circle"
    duration_s = 40.0

    [vehicle]          # overrides of the nominal vehicle (common.vehicle.VehicleParams)
    m = 5.0

    [circle]           # the reference, eq. 19
    rho = 2.0
    xi = 0.7
    beta0 = 0.0

    [initial]          # either a preset of the paper or an explicit polar state
    preset = "example2"          # or: z0 = [1.0, -2.356, 2.232, 0.0, 0.0, 0.0]

    [controller]       # common.scenario.ControllerSettings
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

    [plant]            # common.scenario.PlantSettings (the true vehicle)
    mass_scale = 1.0
    inertia_scale = 1.0
    fan_gain = [1.0, 1.0]        # starboard, port
    disturbance_force_n = [0.0, 0.0]
    disturbance_torque_nm = 0.0

    [sensor]           # common.scenario.SensorSettings (what the autopilot measures)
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
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .reference import reference_circle
from .scenario import (
    PAPER_RHC,
    ControllerSettings,
    PlantSettings,
    Scenario,
    ScenarioSpec,
    SensorSettings,
    builtin_scenario,
    kf_for_sensor,
)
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


class _Vehicle(_Section):
    m: float | None = None
    J: float | None = None
    eta: float | None = None
    psi: float | None = None
    r_J: float | None = None
    f_max: float | None = None
    r_min: float | None = None
    r_max: float | None = None


class _Circle(_Section):
    rho: float = 2.0
    xi: float = 0.7
    beta0: float = 0.0


class _Initial(_Section):
    preset: Literal["example1", "example2"] | None = None
    z0: list[float] | None = Field(default=None, min_length=6, max_length=6)

    @model_validator(mode="after")
    def _one_of(self):
        if (self.preset is None) == (self.z0 is None):
            raise ValueError("give exactly one of 'preset' and 'z0'")
        return self


class _Controller(_Section):
    controller: Literal["rhc", "lqr"] | None = None
    model: Literal["ltv", "lti"] | None = None
    tick_s: float | None = None
    horizon_s: float | None = None
    dt_pred_s: float | None = None
    q_diag: list[float] | None = Field(default=None, min_length=6, max_length=6)
    r_diag: list[float] | None = Field(default=None, min_length=2, max_length=2)
    gain: list[list[float]] | None = None
    force_rate_limit: float | None = None
    time_budget_s: float | None = None
    angle_cost: Literal["wrapped", "continuous"] | None = None
    update_s: float | None = None
    force_continuity: bool | None = None
    paper: bool | None = None  # the preset of common.scenario.PAPER_RHC; explicit keys win
    estimator: Literal["kf", "none"] | None = None


class _Plant(_Section):
    mass_scale: float | None = None
    inertia_scale: float | None = None
    friction_scale: float | None = None
    dt_int_s: float | None = None
    fan_gain: list[float] | None = Field(default=None, min_length=2, max_length=2)
    disturbance_force_n: list[float] | None = Field(default=None, min_length=2, max_length=2)
    disturbance_torque_nm: float | None = None


class _Sensor(_Section):
    pos_noise_m: float | None = None
    angle_noise_rad: float | None = None
    vel_noise: float | None = None
    meas_rate_hz: float | None = None
    latency_s: float | None = None


class _ScenarioFile(_Section):
    name: str | None = None
    duration_s: float = 30.0
    vehicle: _Vehicle = _Vehicle()
    circle: _Circle = _Circle()
    initial: _Initial = _Initial(preset="example2")
    controller: _Controller = _Controller()
    plant: _Plant = _Plant()
    sensor: _Sensor = _Sensor()


def _set(section: BaseModel) -> dict:
    return {k: v for k, v in section.model_dump().items() if v is not None}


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
        c = f.circle
        if f.initial.preset is not None:
            base = builtin_scenario(f.initial.preset, params=params, rho=c.rho, xi=c.xi, beta0=c.beta0)
            z0 = base.z0
        else:
            z0 = tuple(f.initial.z0)
        circle = reference_circle(c.rho, c.xi, c.beta0, params)
        kw = _set(f.controller)
        if kw.pop("paper", False):
            kw = {**PAPER_RHC, **kw}
        for key in ("q_diag", "r_diag"):
            if key in kw:
                kw[key] = tuple(kw[key])
        if "gain" in kw:
            kw["gain"] = tuple(tuple(row) for row in kw["gain"])
        plant = {k: tuple(v) if isinstance(v, list) else v for k, v in _set(f.plant).items()}
        sensor = SensorSettings(**_set(f.sensor))
        settings = ControllerSettings(**kw)
        return ScenarioSpec(
            scenario=Scenario(f.name or name, circle, z0, f.duration_s),
            settings=dataclasses.replace(settings, kf=kf_for_sensor(settings.kf, sensor)),
            plant=PlantSettings(**plant),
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
    return parse_scenario_dict(data, name=path.stem)
