"""MAP.csv: what is read, and every refusal with its file:line, value and expectation;
the same bad input through the command line is one line on stderr and exit 2."""

import pytest

from vinjector.cli import main
from vinjector.physics import map_fit
from vinjector.physics.map_fit import MapRow, read_map_csv

HEADER = "rail_pressure_bar,energizing_time_us,quantity_mg\n"
GOOD = HEADER + "800,400,2.5\n800,600,12.0\n1200,400,6.0\n"


def write(tmp_path, text, name="map.csv", encoding="utf-8"):
    path = tmp_path / name
    path.write_text(text, encoding=encoding)
    return path


def test_reads_rows_with_their_line_numbers(tmp_path):
    rows = read_map_csv(write(tmp_path, GOOD))
    assert rows == [MapRow(800, 400, 2.5, 2), MapRow(800, 600, 12.0, 3),
                    MapRow(1200, 400, 6.0, 4)]


def test_any_column_order_extra_columns_blank_lines_bom_and_semicolons(tmp_path):
    text = ("note,quantity_mg,energizing_time_us,rail_pressure_bar\n"
            "a,2.5,400,800\n\n b , 12 , 600 , 800 \n")
    rows = read_map_csv(write(tmp_path, text))
    assert [(r.rail_pressure_bar, r.energizing_time_us, r.quantity_mg, r.line)
            for r in rows] == [(800, 400, 2.5, 2), (800, 600, 12.0, 4)]
    bom = read_map_csv(write(tmp_path, GOOD, "bom.csv", encoding="utf-8-sig"))
    assert bom == read_map_csv(write(tmp_path, GOOD, "plain.csv"))
    semi = read_map_csv(write(tmp_path, GOOD.replace(",", ";"), "semi.csv"))
    assert semi == bom


BAD = [
    ("missing column",
     "rail_pressure_bar,energizing_time_us,fuel_mg\n800,400,2\n",
     ["map.csv:1:", "missing column quantity_mg", "found: rail_pressure_bar, "
      "energizing_time_us, fuel_mg"]),
    ("non-number", GOOD + "800,4OO,3\n",
     ["map.csv:5:", "energizing_time_us = '4OO' is not a number", "expected us in [0, 20000]"]),
    ("empty cell", GOOD + "800,,3\n", ["map.csv:5:", "energizing_time_us = '' is not a number"]),
    ("NaN", HEADER + "800,400,nan\n",
     ["map.csv:2:", "quantity_mg = nan is not a finite number", "expected mg in [0, 5000]"]),
    ("infinite", HEADER + "800,400,inf\n", ["map.csv:2:", "quantity_mg = inf is not a finite"]),
    ("negative quantity", GOOD + "\n1200,600,-0.5\n",
     ["map.csv:6:", "quantity_mg = -0.5 is negative", "expected mg in [0, 5000]"]),
    ("negative time", HEADER + "800,-10,1\n", ["map.csv:2:", "energizing_time_us = -10 is negative"]),
    ("rail out of range", GOOD + "2500,400,3\n",
     ["map.csv:5:", "rail_pressure_bar = 2500 is out of range", "expected bar in [10, 2000]"]),
    ("rail below range", HEADER + "5,400,3\n", ["map.csv:2:", "rail_pressure_bar = 5 is out of range"]),
    ("time out of range", HEADER + "800,25000,3\n",
     ["map.csv:2:", "energizing_time_us = 25000 is out of range", "[0, 20000]"]),
    ("short row", GOOD + "800,400\n", ["map.csv:5:", "2 values, expected 3"]),
    ("empty file", "", ["map.csv: empty", "expected a header line"]),
    ("header only", HEADER, ["map.csv: no rows after the header"]),
]


@pytest.mark.parametrize("case,text,words", BAD, ids=[b[0] for b in BAD])
def test_refusals_name_file_line_value_and_expectation(tmp_path, case, text, words):
    with pytest.raises(ValueError) as info:
        read_map_csv(write(tmp_path, text))
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, message


def test_not_utf8(tmp_path):
    path = tmp_path / "map.csv"
    path.write_bytes(HEADER.encode() + b"800,400,\xff\xfe\n")
    with pytest.raises(ValueError, match="not UTF-8 text"):
        read_map_csv(path)


# --- the same through the command line: exit 2, one line, no traceback, nothing fitted ---

def _cli_cases(tmp_path):
    cases = []
    for case, text, words in BAD:
        path = write(tmp_path, text, name=f"{case.replace(' ', '-')}.csv")
        word = words[0].replace("map.csv", path.name)
        cases.append((["calibrate", "--map", str(path), "--out", str(tmp_path / "o.toml")],
                      word))
        cases.append((["validate", "--map", str(path)], word))
    good = write(tmp_path, GOOD, name="good.csv")
    out = str(tmp_path / "o.toml")
    cases += [
        (["calibrate", "--map", str(good), "--free", "nozzle_hole_diam", "--out", out],
         "closest is 'nozzle_hole_diameter_m'"),
        (["calibrate", "--map", str(good), "--free", "nozzle_hole_diameter_m,preload",
          "--out", out], "'preload' is not a parameter name"),
        (["calibrate", "--map", str(good), "--free", "nozzle_hole_diameter_m,"
          "nozzle_hole_diameter_m", "--out", out], "named twice"),
        (["calibrate", "--map", str(good), "--free", ",", "--out", out], "names no parameter"),
        (["calibrate", "--map", str(tmp_path / "absent.csv"), "--out", out], "absent.csv"),
        (["calibrate", "--map", str(good), "--injector", "no-such", "--out", out],
         "unknown injector preset 'no-such'"),
        (["calibrate", "--map", str(good), "--workers", "0", "--out", out], "--workers 0"),
        (["calibrate", "--map", str(good), "--from-defaults", "--out", out], "--from-defaults"),
        (["calibrate", "--free", "nozzle_hole_diameter_m", "--out", out], "goes with --map"),
        (["validate", "--map", str(good), "--solver", "reference"], "--solver reference goes"),
        (["validate", "--tolerance", "3"], "--tolerance goes with --map"),
        (["calibrate", "--workers", "2", "--out", out], "--workers goes with --map"),
        (["validate", "--map", str(good), "--tolerance", "-3"], "above 0"),
        (["validate", "--map", str(good), "--tolerance", "five"], "not a percentage"),
        (["calibrate", "--map", str(good), "--free", ",".join(
            ["nozzle_hole_diameter_m", "inlet_orifice_diameter_m", "outlet_orifice_diameter_m",
             "armature_spring_preload_n"]), "--out", out],
         "3 rows for 4 free parameters"),
    ]
    return cases


def test_bad_input_through_main_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    calls = []

    def no_fit(*args, **kwargs):      # refusals come before anything is simulated
        calls.append(args)
        raise AssertionError("simulated despite bad input")

    monkeypatch.setattr(map_fit, "simulate_shot", no_fit)
    for argv, word in _cli_cases(tmp_path):
        code = run_main(argv)
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        assert code == 2, (argv, code, err)
        assert len(lines) == 1 and word in lines[0], (argv, err)
        assert "Traceback" not in err and out == "", (argv, out)
    assert calls == []


def run_main(argv):
    """main()'s exit status; argparse's own refusals exit through SystemExit."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code
