"""Scenario parsing: units converted once, every kind of bad input gets one clear error."""
import re

import pytest

from conftest import REFERENCE, parse_raw
from rocketsled_mb import scenario
from rocketsled_mb.errors import InputError


def test_reference_parses_in_si():
    s = scenario.load(REFERENCE)
    assert s.track.gauge == pytest.approx(1.2)
    assert s.slipper.vertical_clearance == pytest.approx(3e-3)
    assert s.contact.v_stiction == pytest.approx(0.1)
    # paper numbers in Adams mm units: 1e8 N/mm^2.2 and 1e4 N*s/mm
    assert s.contact.stiffness == pytest.approx(1e8 * 1000**2.2, rel=1e-12)
    assert s.contact.damping == pytest.approx(1e7)


def test_metre_preset_is_the_other_reading():
    s = scenario.load(REFERENCE, ["contact.preset='adams-m'"])
    assert s.contact.stiffness == pytest.approx(1e8)
    assert s.contact.damping == pytest.approx(1e4)


def test_overrides_are_validated_like_the_file():
    s = scenario.load(REFERENCE, ["run.duration='0.5 s'", "track.seed=7", "slipper.vertical_clearance='4 mm'"])
    assert (s.run.duration, s.track.seed, s.slipper.vertical_clearance) == (0.5, 7, pytest.approx(4e-3))
    with pytest.raises(InputError, match=r"run\.dt.*quantity"):
        scenario.load(REFERENCE, ["run.dt=1e-5"])


def test_every_value_line_says_where_it_comes_from():
    for n, line in enumerate(REFERENCE.read_text().splitlines(), 1):
        if re.match(r"^\s*[A-Za-z_]+\s*=", line) and not re.match(r"^(name|description)\s*=", line):
            assert re.search(r"#\s*(paper|assumed)", line), f"line {n} has no 'paper:' or 'assumed:' note: {line}"


@pytest.mark.parametrize("path,value,pattern", [
    (("slipper", "vertical_clearence"), "3 mm", r"slipper\.vertical_clearence.*did you mean 'vertical_clearance'"),
    (("slipper", "mass"), "25 m", r"slipper\.mass.*convertible to kg"),
    (("slipper", "mass"), "-5 kg", r"slipper\.mass.*>= 0"),
    (("driver", "mass"), "0 kg", r"driver\.mass.*> 0"),
    (("run", "dt"), "nan s", r"run\.dt.*finite"),
    (("run", "dt"), 1e-5, r"run\.dt.*unit"),
    (("track", "spectrum"), "fra7", r"track\.spectrum.*one of"),
    (("contact", "mu_dynamic"), 0.9, r"contact\.mu_dynamic.*mu_static"),
    (("driver", "slipper_x"), ["0 m", "3.5 m"], r"driver\.slipper_x.*inside"),
    (("product", "x_back"), "2 m", r"product\.x_back.*driver\.x_front"),
    (("slipper", "pin_height"), "0.05 m", r"slipper\.pin_height"),
    (("track", "grid"), "1 m", r"track\.grid.*resolve"),
])
def test_bad_input_names_field_value_and_expectation(raw_reference, path, value, pattern):
    raw_reference[path[0]][path[1]] = value
    with pytest.raises(InputError, match=pattern):
        parse_raw(raw_reference)


def test_missing_key_is_named(raw_reference):
    del raw_reference["slipper"]["compliance_stiffness"]
    with pytest.raises(InputError, match=r"slipper\.compliance_stiffness.*required"):
        parse_raw(raw_reference)


def test_unknown_top_level_section(raw_reference):
    raw_reference["contactt"] = {}
    with pytest.raises(InputError, match=r"contactt.*did you mean 'contact'"):
        parse_raw(raw_reference)
