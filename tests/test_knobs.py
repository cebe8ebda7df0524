"""Every setting is one knob: its flag, its scenario-file key, its parameter and its range check all
come from the declaration (common/knobs.py, common/settings.py), checked here knob by knob."""

import dataclasses
import math

import pytest

from rhcflight.autopilot.params import PARAMS, param
from rhcflight.common.knobs import Knob, knob
from rhcflight.common.options import FLIGHT_OPTIONS, resolve_spec
from rhcflight.common.scenario import ScenarioSpec, example2
from rhcflight.common.scenario_schema import parse_scenario_dict
from rhcflight.common.settings import SECTIONS, ControllerSettings
from rhcflight.autopilot.app import build_parser as autopilot_parser
from rhcflight.ground.sim import build_parser

KNOBS = [(sec, name, spec, default) for sec in SECTIONS for name, spec, default in sec.knobs()]
#: A valid value other than the default where the generic one (_other_value) would break a rule
#: that ties knobs together (a whole number of steps, of ticks, the floor).
VALID = {"circle.rho": 1.9, "controller.tick_s": 0.05, "controller.horizon_s": 2.0, "controller.dt_pred_s": 0.05,
         "tuning.hard_hold": 20, "plant.dt_int_s": 0.002, "sensor.latency_s": 0.05,
         # an inclusion circle Example 2 fits in (its start and circle inside, 0.05 m to spare)
         "controller.inclusion": (0.1, 0.0, 2.9),
         # damage in flight: a time, then gains in [0, 1.5], a side 0 or 1 and a force; a dropout t0 < t1
         "plant.fan_fault": (20.0, 1.0, 0.6), "plant.fan_stuck": (20.0, 1.0, 3.75), "sensor.dropout_s": (10.0, 10.5)}
#: Knobs that only go together with another (flown by their own tests: --paper, the vehicle files).
TOGETHER = {"controller.update_s", "controller.force_continuity", "vehicle.r_min", "vehicle.r_max", "vehicle.f_max",
            "vehicle.m", "vehicle.eta", "vehicle.psi", "vehicle.J", "vehicle.r_J"}


def _cases(keep):
    return [pytest.param(*k, id=f"{k[0].name}.{k[1]}") for k in KNOBS if keep(*k)]


def _held(spec: ScenarioSpec, sec):
    """The section's object in ``spec`` (``settings.kf`` ...)."""
    obj = spec
    for part in sec.spec.split("."):
        obj = getattr(obj, part)
    return obj


def _other_value(spec: Knob, default):
    """A valid value other than the default (the first choice that differs; a number inside the
    range), or None when there is none to try."""
    if spec.choices:
        return next(c for c in spec.choices if c != default)
    if spec.kind is bool:
        return not default
    if spec.kind is str:  # a file name
        return "design.npz"
    if isinstance(spec.size, tuple):
        return None
    lo = spec.lo if spec.lo is not None else (0.0 if spec.positive else -1.0)
    hi = spec.hi if spec.hi is not None else lo + 2.0
    if spec.flight is not None:  # inside both ranges: a parameter write must take it too
        lo, hi = max(lo, spec.flight[0]), min(hi, spec.flight[1])
    v = lo + (hi - lo) * 0.37
    v = round(v) if spec.kind is int else v
    if spec.size is not None:
        return tuple(v for _ in range(spec.size))
    return v


def test_every_flag_is_declared_once_and_every_process_knows_it():
    flags = [spec.cli for _, _, spec, _ in KNOBS if spec.cli]
    assert len(flags) == len(set(flags))
    assert set(flags) <= set(FLIGHT_OPTIONS)
    names = [n for _, _, spec, _ in KNOBS for n in spec.params]
    assert len(names) == len(set(names)) and all(len(n) <= 16 for n in names)


@pytest.mark.parametrize("sec, name, spec, default", _cases(lambda *k: True))
def test_a_knob_default_passes_its_own_check(sec, name, spec, default):
    assert spec.check(name, default) == default
    assert getattr(sec.cls(), name) == default if sec.name != "circle" else True


def _value(sec, name, spec, default):
    return VALID.get(f"{sec.name}.{name}", _other_value(spec, default))


def _text(value) -> str:
    if isinstance(value, tuple):
        return ",".join(f"{v:g}" for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


@pytest.mark.parametrize("sec, name, spec, default", _cases(
    lambda sec, name, spec, default: spec.cli and f"{sec.name}.{name}" not in TOGETHER
    and _value(sec, name, spec, default) is not None))
def test_a_knobs_flag_sets_it(sec, name, spec, default):
    value = _value(sec, name, spec, default)
    argv = [spec.cli] if spec.kind is bool else [f"{spec.cli}={_text(value)}"]  # "=": a negative value too
    parser = autopilot_parser() if sec.where_of(spec) == "autopilot" else build_parser()  # rhc-sim's, else
    got = _held(resolve_spec(parser.parse_args(argv)), sec)
    assert getattr(got, name) == pytest.approx(value), (argv, getattr(got, name))


@pytest.mark.parametrize("sec, name, spec, default", _cases(
    lambda sec, name, spec, default: spec.scenario and f"{sec.name}.{name}" not in TOGETHER
    and _value(sec, name, spec, default) is not None))
def test_a_knobs_file_key_sets_it(sec, name, spec, default):
    value = _value(sec, name, spec, default)
    data = {sec.name: {name: list(value) if isinstance(value, tuple) else value}}
    got = _held(parse_scenario_dict(data, name="knob"), sec)
    assert getattr(got, name) == pytest.approx(value)


@pytest.mark.parametrize("sec, name, spec, default", _cases(lambda sec, name, spec, default: spec.hi is not None
                                                            or spec.lo is not None))
def test_a_value_outside_the_range_is_refused_naming_the_knob_and_the_limit(sec, name, spec, default):
    bad = (spec.hi + 1 + abs(spec.hi)) if spec.hi is not None else (spec.lo - 1 - abs(spec.lo))
    bad = int(bad) if spec.kind is int else float(bad)
    with pytest.raises(ValueError) as exc:
        spec.check(name, (bad,) * spec.size if isinstance(spec.size, int) else bad)
    text = str(exc.value)
    assert text.startswith(f"{name}=") and any(f"{b:g}" in text for b in (spec.lo, spec.hi) if b is not None), text
    for junk in (math.nan, math.inf, "1", True):
        if spec.kind in (int, float) and not spec.size:
            with pytest.raises(ValueError, match=name):
                spec.check(name, junk)


def test_every_knob_parameter_reads_and_writes_its_field():
    view = ScenarioSpec(example2())

    class View:
        circle = view.scenario.circle
        settings = view.settings

    for sec, name, spec, default in KNOBS:
        for k, pname in enumerate(spec.params):
            p = param(pname)
            assert p.target.startswith(f"{sec.view}.{name}")
            held = default[k] if spec.size else default
            assert p.read(View) == (float(spec.choices.index(held)) if spec.choices else float(held)), pname
            assert p.lo <= p.read(View) <= p.hi  # the default is writable in flight
    assert [p.name for p in PARAMS][-1] == "FS_STALE_TICKS"  # the constants after the knobs


def test_a_new_knob_is_one_declaration():
    """A settings class of one new knob: its check, its docs row and its default follow."""
    from rhcflight.common.knobs import Section, check_knobs, markdown_table

    @dataclasses.dataclass(frozen=True)
    class Extra:
        gain_scale: float = knob(1.0, "a scale", range=(0.5, 2.0), cli="--gain-scale", param="X_GAIN_SCALE")

        def __post_init__(self):
            check_knobs(self)

    with pytest.raises(ValueError, match=r"gain_scale=3 must lie in \[0.5, 2\]"):
        Extra(gain_scale=3.0)
    table = markdown_table([Section("extra", Extra, "extra", "extra", "control", "a test")])
    assert "| `gain_scale` |  | [0.5, 2] | 1 | `--gain-scale` | `X_GAIN_SCALE` | a scale |" in table


def test_tuning_travels_with_the_settings():
    st = ControllerSettings(tuning=dataclasses.replace(ControllerSettings().tuning, max_iter=100))
    assert st.tuning.max_iter == 100 and st != ControllerSettings()
    got = parse_scenario_dict({"tuning": {"max_iter": 100, "hard_solver": "none"}}, name="t").settings.tuning
    assert (got.max_iter, got.hard_solver) == (100, "none")
