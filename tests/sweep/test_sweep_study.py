"""Study files: the format, every mistake with its line, the draws."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from vinjector.physics import InjectorParameters
from vinjector.sweep import StudyError, make_study, parse_study_text
from vinjector.sweep.engine import Batch, Plan, injector_seed, run_batch, unit_draws

GOOD = """\
[study]
name = "t"
injector = "paper"
injectors = 4
seed = 7

[operating_points]
energizing_time = "0.5ms:1ms:0.25ms"
rail_pressure = ["500bar", "1000bar"]

[scatter]
nozzle_hole_diameter_m = { distribution = "normal", sigma = "1%" }
armature_spring_preload_n = { distribution = "uniform", within = 0.5 }
"""


def mistakes(text: str) -> list:
    with pytest.raises(StudyError) as info:
        parse_study_text(textwrap.dedent(text), "s.toml")
    return info.value.mistakes


def test_good_study_parses_with_units_and_ranges():
    s = parse_study_text(GOOD)
    assert s.injectors == 4 and s.seed == 7 and s.method == "monte-carlo"
    assert [p.pulses[0].energizing_time_s for p in s.programs] == pytest.approx(
        [0.5e-3, 0.75e-3, 1e-3])
    assert s.rails_pa == (500e5, 1000e5)
    base = InjectorParameters.preset("paper")
    nozzle, spring = s.scatter
    assert nozzle.width == pytest.approx(0.01 * base.nozzle_hole_diameter_m)
    assert nozzle.relative == 0.01 and nozzle.truncate_sigma == 3.0
    assert spring.width == 0.5 and spring.relative is None       # absolute, in N
    assert s.shots == 4 * 3 * 2 and s.operating_points == 6


def test_patterns_pilot_dwell_main():
    s = parse_study_text("""\
[study]
injectors = 2
seed = 1
[operating_points]
rail_pressure = "800bar"
[[operating_points.pattern]]
name = "pilot-main"
pulses = [
  { label = "pilot", energizing_time = "0.6ms" },
  { label = "main", energizing_time = "1ms", dwell = "1ms" },
]
""")
    assert s.kind == "patterns" and s.programs[0].name == "pilot-main"
    pilot, main = s.programs[0].pulses
    assert (pilot.label, main.label) == ("pilot", "main")
    assert main.dwell_s == pytest.approx(1e-3) and pilot.dwell_s == 0.0
    assert s.shots == 2 * 2


@pytest.mark.parametrize("line, text, words", [
    (12, GOOD.replace("nozzle_hole_diameter_m", "nozle_hole_diameter_m"),
     ["unknown parameter 'nozle_hole_diameter_m'", "nozzle_hole_diameter_m"]),
    (13, GOOD.replace("within = 0.5", "within = 900.0"),
     ["armature_spring_preload_n", "leaving the parameter's range"]),
    (4, GOOD.replace("injectors = 4", "injectors = -3"), ["-3", "positive whole number"]),
    (5, GOOD.replace("seed = 7", "seed = -1"), ["seed = -1 is negative"]),
    (8, GOOD.replace('"0.5ms:1ms:0.25ms"', '"0.5:1:0.25"'), ["has no unit"]),
    (9, GOOD.replace('"1000bar"', '"2500bar"'), ["2500 bar", "outside the model's range"]),
    (3, GOOD.replace('"paper"', '"papr"'), ["unknown injector preset 'papr'"]),
    (12, GOOD.replace('sigma = "1%"', 'sigma = "1"'), ["relative width is written with %"]),
    (12, GOOD.replace('sigma = "1%"', 'within = "1%"'), ["within does not apply"]),
    (13, GOOD.replace('"uniform"', '"gauss"'), ["distribution 'gauss' is not known"]),
    (8, GOOD.replace('"0.5ms:1ms:0.25ms"', '[]'), ["energizing_time is empty"]),
    (9, GOOD.replace('["500bar", "1000bar"]', '[]'), ["rail_pressure is empty"]),
    (4, GOOD.replace("injectors = 4", "injectors = 2.5"), ["not a whole number"]),
    (12, GOOD.replace('sigma = "1%"', 'sigma = true'), ["not a number or a percentage"]),
    (3, GOOD.replace('name = "t"', 'name = "t"\nmethd = "sobol"'), ["unknown key 'methd'",
                                                                    "method"]),
])
def test_each_mistake_has_its_line(line, text, words):
    found = mistakes(text)
    assert len(found) == 1, found
    m = found[0]
    assert m.line == line, str(m)
    for w in words:
        assert w in str(m), str(m)
    assert str(m).startswith(f"s.toml:{line}: ")


def test_a_normal_truncated_beyond_the_range_is_refused_with_the_truncation_hint():
    text = GOOD.replace('sigma = "1%"', 'sigma = "40%", truncate = 3')
    (m,) = mistakes(text)
    assert m.line == 12 and "fewer sigmas" in str(m)
    # at 2 sigmas the same scatter stays inside (0.2 .. 1.8 x nominal)
    s = parse_study_text(GOOD.replace('sigma = "1%"', 'sigma = "40%", truncate = 2'))
    assert s.scatter[0].low > 0


def test_every_mistake_at_once_sorted_by_line():
    text = GOOD.replace("injectors = 4", "injectors = 0").replace(
        "nozzle_hole_diameter_m", "nozzle_diameter").replace('"500bar"', '"5"')
    lines = [m.line for m in mistakes(text)]
    assert lines == [4, 9, 12]


def test_toml_syntax_error_has_its_line():
    (m,) = mistakes(GOOD.replace("seed = 7", "seed = = 7"))
    assert m.line == 5 and "not valid TOML" in str(m)


def test_sobol_needs_a_power_of_two_and_a_scatter():
    (m,) = mistakes(GOOD.replace('name = "t"', 'name = "t"\nmethod = "sobol"').replace(
        "injectors = 4", "injectors = 6"))
    assert m.line == 5 and "power of 2" in str(m)
    text = GOOD.replace('name = "t"', 'name = "t"\nmethod = "sobol"').replace(
        "injectors = 4", "injectors = 8")
    text = text[:text.index("[scatter]")]
    (m,) = mistakes(text)
    assert "at least one scattered parameter" in str(m)


def test_needle_seat_against_guide_checked_at_the_extremes():
    # Each alone within its range, but at the corner the seat reaches the guide.
    text = GOOD.replace("[scatter]\n", "[scatter]\nneedle_seat_diameter_m = { distribution = "
                        "\"uniform\", within = \"60%\" }\nneedle_guide_diameter_m = { "
                        "distribution = \"uniform\", within = \"40%\" }\n")
    found = mistakes(text)
    assert any("needle_seat_diameter_m" in str(m) and "must be smaller" in str(m)
               for m in found), found


def test_child_seed_is_the_spawned_child():
    children = np.random.SeedSequence(1234).spawn(50)
    for i in (0, 1, 17, 49):
        a = np.random.default_rng(children[i]).random(5)
        b = np.random.default_rng(injector_seed(1234, i)).random(5)
        assert np.array_equal(a, b)
    # a batch's draws do not depend on where the batch starts
    assert np.array_equal(unit_draws(9, 0, 10, 3)[4:7], unit_draws(9, 4, 7, 3))


def test_draws_follow_their_distributions_and_stay_inside():
    s = parse_study_text(GOOD.replace("injectors = 4", "injectors = 4000"))
    plan = Plan.of(s)
    from vinjector.sweep.engine import parameter_values

    values = parameter_values(plan, 0, 4000, None)
    nozzle, spring = s.scatter
    x = values[:, 0]
    assert nozzle.low <= x.min() and x.max() <= nozzle.high
    # normal truncated at 3 sigma: std 0.986 sigma
    assert np.std(x) == pytest.approx(0.986 * nozzle.width, rel=0.05)
    assert np.mean(x) == pytest.approx(nozzle.nominal, abs=0.05 * nozzle.width)
    y = values[:, 1]
    assert spring.low <= y.min() and y.max() <= spring.high
    assert np.std(y) == pytest.approx(spring.width / np.sqrt(3), rel=0.05)


def test_batch_split_does_not_change_a_row():
    s = parse_study_text(GOOD)
    plan = Plan.of(s)
    whole = run_batch(plan, Batch(1, 0, 4, 0, 3))
    parts = [run_batch(plan, Batch(1, 0, 1, 0, 3)), run_batch(plan, Batch(1, 1, 4, 0, 2)),
             run_batch(plan, Batch(1, 1, 4, 2, 3))]
    key = {(int(i), int(o)): q for p in parts
           for i, o, q in zip(p["injector"], p["op"], p["quantity_mg"])}
    assert len(key) == 12
    for i, o, q in zip(whole["injector"], whole["op"], whole["quantity_mg"]):
        assert key[(int(i), int(o))] == q


def test_pattern_rows_sum_their_pulses():
    s = make_study(rail_pressure_pa="800bar", injectors=2, seed=3, patterns=[
        {"name": "pm", "pulses": [{"label": "pilot", "energizing_time": "0.6ms"},
                                  {"label": "main", "energizing_time": "1ms",
                                   "dwell": "1ms"}]}],
        scatter={"nozzle_hole_diameter_m": {"distribution": "uniform", "within": "2%"}})
    cols = run_batch(Plan.of(s), Batch(0, 0, 2, 0, 1))
    assert list(cols["pattern"]) == ["pm", "pm"]
    np.testing.assert_array_equal(cols["quantity_mg"],
                                  cols["pilot_quantity_mg"] + cols["main_quantity_mg"])
    assert np.all(cols["main_quantity_mg"] > 10)
