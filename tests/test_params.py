"""The parameter table is the one source: its ranges, the docs' table, the ground station's metadata,
the ``--params`` reader."""

import math

import pytest

from rhcflight.autopilot.params import PARAMS, ParamError, param, param_metadata, read_param_file
from rhcflight.common.scenario import ScenarioSpec, example2
from rhcflight.ground.doc_tables import stale

def test_the_docs_tables_are_the_generated_ones():
    """docs/mavlink.md's parameter table and docs/settings.md's from their declarations (make docs)."""
    assert stale() == []


@pytest.mark.parametrize("p", PARAMS, ids=[p.name for p in PARAMS])
def test_every_parameter_refuses_outside_its_range_naming_the_limit(p):
    if not p.writable:
        with pytest.raises(ParamError, match="read only"):
            p.check(p.value)
        return
    assert p.check(p.lo) == p.lo and p.check(p.hi) == p.hi
    for bad in (math.nan, math.inf, -math.inf, True, "1"):
        with pytest.raises(ParamError, match=p.name):
            p.check(bad)
    for bad in (p.lo - 1.0, p.hi + 1.0, 3.4e38, -3.4e38):
        with pytest.raises(ParamError) as exc:
            p.check(bad)
        assert p.name in str(exc.value) and (("must be one of" in str(exc.value)) if p.choices
                                             else f"[{p.lo:g}, {p.hi:g}]" in str(exc.value))


def test_the_defaults_lie_in_the_ranges_and_read_back():
    spec = ScenarioSpec(example2())

    class View:
        circle, settings = spec.scenario.circle, spec.settings

    for p in PARAMS:
        v = p.read(View)
        if p.writable:
            assert p.check(v) == v, p.name
    assert param("CTRL_TYPE").read(View) == 0.0 and param("Q_RDOT").read(View) == 10.0


def test_the_ground_station_metadata_has_every_parameter_with_its_limits():
    spec = ScenarioSpec(example2())

    class View:
        circle, settings = spec.scenario.circle, spec.settings

    meta = param_metadata(View)
    assert meta["version"] == 1 and [e["name"] for e in meta["parameters"]] == [p.name for p in PARAMS]
    by = {e["name"]: e for e in meta["parameters"]}
    assert by["Q_BETA"]["min"] == 1e-3 and by["Q_BETA"]["max"] == 1e3 and by["Q_BETA"]["type"] == "Float"
    assert by["CTRL_TYPE"]["values"] == [{"value": 0, "description": "RHC"}, {"value": 1, "description": "LQR"}]
    assert by["FS_STALE_TICKS"]["readOnly"] and by["CIRC_RADIUS"]["default"] == 2.0


def test_a_param_file_is_checked_against_the_ranges_and_skips_read_only_ones_with_a_note(tmp_path):
    f = tmp_path / "p.parm"
    f.write_text("# saved by MAVProxy\nQ_R 2.0\nFS_STALE_TICKS 5\nRHC_HORIZON,2.5\n")
    assert read_param_file(f) == [(2, "Q_R", 2.0), (4, "RHC_HORIZON", 2.5)]
    f.write_text("Q_BETA 3.4e38\n")
    with pytest.raises(ValueError, match=r"line 1: Q_BETA=3.4e\+38: must lie in \[0.001, 1000\]"):
        read_param_file(f)
    f.write_text("FS_STALE_TICKS 9\nQ_R 3\n")  # a read-only one skipped with a note, even another value
    notes: list = []
    assert read_param_file(f, notes) == [(2, "Q_R", 3.0)]
    assert notes == ["--params %r line 1: FS_STALE_TICKS is read only (its value is 5, not the file's 9): skipped"
                     % str(f)]
    f.write_text("\x1b[31mQ_R 1\n")
    with pytest.raises(ValueError, match="unknown parameter"):
        read_param_file(f)
