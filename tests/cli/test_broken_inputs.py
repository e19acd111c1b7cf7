"""Every subcommand over a corpus of broken inputs: one line on stderr, exit status 2 (1 for
a check that fails), never a traceback, in bounded time and memory.

Each case is argv plus the files it names (generated here, in the test's directory). All
cases run in-process through ``vinjector.cli.main`` (one import for the whole corpus instead
of ~1 s each), under a 10 s alarm and with the growth of the process's peak RSS checked.
The cases about resources (nesting, file size, runaway counts, hostile strings) also run in
a subprocess with ``RLIMIT_AS`` at 500 MB and a 10 s timeout, which is the real bound: an
in-process run cannot be capped without capping pytest itself.
"""

from __future__ import annotations

import io
import json
import os
import resource
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import pytest

from vinjector.cli import main

TIME_LIMIT_S = 10
MEMORY_LIMIT_BYTES = 500 * 1024 * 1024


@dataclass
class Case:
    id: str
    argv: list[str]
    files: dict[str, bytes | str | Callable[[], bytes | str]] = field(default_factory=dict)
    code: int = 2
    expect: str = ""        # in stdout or stderr (what the one line must say)
    lines: int = 1          # lines on stderr
    sub: bool = False       # also in a subprocess with the memory cap


CASES: list[Case] = []


def case(id, argv, files=None, code=2, expect="", lines=1, sub=False):
    CASES.append(Case(id, argv.split() if isinstance(argv, str) else argv, files or {}, code,
                      expect, lines, sub))


# ------------------------------------------------------------------ file builders


def nested(depth: int, key: str = "x") -> str:
    return f"{key} = " + "[" * depth + "]" * depth + "\n"


def mcap_bytes(messages=(), metadata=(), raw: dict[str, bytes] | None = None) -> bytes:
    """A valid MCAP file: ``messages`` are (topic, JSON value or raw bytes)."""
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start("", "vinjector-test")
    for name, data in metadata:
        w.add_metadata(name, data)
    schema = w.register_schema("record", "jsonschema", b"{}")
    channels: dict[str, int] = {}
    for k, (topic, data) in enumerate(messages):
        if topic not in channels:
            channels[topic] = w.register_channel(topic, "json", schema)
        body = data if isinstance(data, bytes) else json.dumps(data).encode()
        w.add_message(channels[topic], log_time=k, publish_time=k, data=body)
    w.finish()
    return buf.getvalue()


def hostile_chunk(data: bytes, length: int = 2**62) -> bytes:
    """``data`` (an MCAP file) cut short inside its first chunk, whose length field then
    claims ``length`` bytes: no killed writer leaves that."""
    pos = 8
    while data[pos] != 0x06:  # the Chunk opcode
        pos += 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
    cut = bytearray(data[:pos + 30])
    cut[pos + 1:pos + 9] = length.to_bytes(8, "little")
    return bytes(cut)


PARAMS_META = [("injector.1.parameters", {"nozzle_hole_diameter_m": "0.0002"})]


def shot_log(record) -> Callable[[], bytes]:
    return lambda: mcap_bytes([("/injector/1/shot", record)], PARAMS_META)


def frame(**over):
    d = {"timestamp": 1.0, "arbitration_id": 0x100, "is_extended_id": False, "dlc": 8,
         "data": [0] * 8}
    d.update(over)
    return d


def device_log(messages) -> Callable[[], bytes]:
    return lambda: mcap_bytes(messages, [("vinjector.device", {"interface": "virtual"})])


def scenario(*steps: str, head: str = "") -> str:
    return head + "".join(f"[[steps]]\n{s.strip()}\n" for s in steps)


ENGINE = 'kind = "engine_state"\nRailPressure = "500bar"'
INJECT = 'kind = "inject"\nCylinder = 1\nPulseType = "MAIN"\nEnergizingTime = "1ms"'


def cycle(speed="800", cycles="1", order="[1, 2]", extra=""):
    return (f'kind = "engine_cycle"\nfiring_order = {order}\nspeed = {speed}\ncycles = {cycles}\n'
            f'pattern = [{{ PulseType = "MAIN", EnergizingTime = "800us" }}]\n{extra}')


def stream(extra):
    return f'kind = "stream"\nPulseType = "MAIN"\nEnergizingTime = "1ms"\n{extra}'


def big_scenario() -> str:
    step = '[[steps]]\nkind = "wait"\nduration = "1us"\nlabel = "%s"\n' % ("w" * 60)
    return step * 25_000  # about 2 MB


# ------------------------------------------------------------------ parameter files

PARAMETER_FILES = {
    "parameters-5": ("parameters = 5\n", "is not a table"),
    "sources-5": ("sources = 5\n", "is not a table"),
    "string": ('[parameters]\nnozzle_hole_diameter_m = "x"\n', "is not a number"),
    "array": ("[parameters]\nnozzle_hole_diameter_m = [1]\n", "is not a number"),
    "bool": ("[parameters]\nnozzle_hole_diameter_m = true\n", "is not a number"),
    "date": ("[parameters]\nnozzle_hole_diameter_m = 1979-05-27\n", "is not a number"),
    "nan": ("[parameters]\nnozzle_hole_diameter_m = nan\n", "finite"),
    "inf": ("[parameters]\nnozzle_hole_diameter_m = -inf\n", "finite"),
    "huge": ("[parameters]\nnozzle_hole_diameter_m = 1e308\n", "allowed range"),
    "negative": ("[parameters]\nnozzle_hole_diameter_m = -1\n", "allowed range"),
    "unknown-name": ("[parameters]\nfoo = 1\n", "unknown parameter"),
    "unknown-table": ("[bogus]\nfoo = 1\n", "unknown table"),
    "subtable": ("[parameters.x]\ny = 1\n", "unknown parameter"),
    "preset-unknown": ('preset = "nope"\n', "unknown injector preset"),
    "preset-5": ("preset = 5\n", "not a preset name"),
    "not-toml": ("this is = not = toml\n", "not valid TOML"),
    "binary": (bytes(range(256)) * 4, "not valid TOML"),
    "source-number": ("[parameters]\nnozzle_hole_count = 6\n[sources]\nnozzle_hole_count = 5\n",
                      "p.toml:4: [sources] nozzle_hole_count = 5 is not a string"),
    "value-line": ('[meta]\nnote = "x"\n[parameters]\nnozzle_hole_count = "six"\n',
                   "p.toml:4: parameter nozzle_hole_count = 'six' is not a number"),
}
# One command each, so that every command that takes --params meets bad parameter files.
_PARAM_COMMANDS = ["shot --et 1ms --rail 500bar", "validate", "sensitivity", "calibrate",
                   "map --et 1ms --rail 500bar", "serve --duration 1s"]
for k, (name, (text, expect)) in enumerate(PARAMETER_FILES.items()):
    case(f"params-{name}", f"{_PARAM_COMMANDS[k % len(_PARAM_COMMANDS)]} --params p.toml",
         {"p.toml": text}, expect=expect)
case("params-deep", "shot --et 1ms --rail 500bar --params p.toml", {"p.toml": "[parameters]\n"
     + nested(5000)}, expect="nested too deeply", sub=True)
case("params-big", "validate --params p.toml", {"p.toml": lambda: "[meta]\n" + "# x\n" * 600_000},
     expect="more than the 1000000", sub=True)
case("params-dev-zero", "shot --et 1ms --rail 500bar --params /dev/zero",
     expect="more than the 1000000", sub=True)
case("params-missing", "shot --et 1ms --rail 500bar --params nope.toml",
     expect="No such file")
case("params-directory", "shot --et 1ms --rail 500bar --params .", expect="Is a directory")
case("injector-unknown", "shot --et 1ms --rail 500bar --injector nope",
     expect="unknown injector preset")
case("injector-unknown-validate", "validate --injector nope", expect="unknown injector preset")

# ------------------------------------------------------------------ scenario files
# `scenario check`: the mistakes on stdout, one line on stderr, exit status 1.

SCENARIOS = {
    "deep-array": (scenario('kind = "wait"\nduration = "1ms"\n' + nested(5000)), "nested deeper"),
    "deep-expect": (scenario(INJECT + "\nexpect = { Quantity = " + "{ a = " * 3000 + "1"
                             + " }" * 3000 + " }"), "nested deeper"),
    "nesting-17": (scenario('kind = "wait"\nduration = "1ms"\n' + nested(17)), "nested deeper"),
    "big-file": (big_scenario, "more than the 1000000"),
    "speed-tiny": (scenario(ENGINE, cycle(speed="1e-300")), "longer than the 24 h"),
    "speed-inf": (scenario(ENGINE, cycle(speed="inf")), "must be a number > 0"),
    "speed-nan": (scenario(ENGINE, cycle(speed="nan")), "must be a number > 0"),
    "speed-above-dbc": (scenario(ENGINE, cycle(speed="1e300")), "EngineSpeed range"),
    "speed-string-exponent": (scenario(ENGINE, cycle(speed='"1e9rpm"')), "is not in rpm"),
    "cycles-1e9": (scenario(ENGINE, cycle(cycles="1000000000")), "more than the 100000000"),
    "cycles-24h": (scenario(ENGINE, cycle(cycles="1000000")), "longer than the 24 h"),
    "repeat-1e9": (scenario(ENGINE, INJECT + "\nrepeat = 1000000000"), "more than the 10000"),
    "stream-count-1e9": (scenario(ENGINE, stream("rate = 1000\ncount = 1000000000")),
                         "more than the 100000000"),
    "stream-duration-1e9s": (scenario(ENGINE, stream('rate = 1000\nduration = "1e9s"')),
                             "longer than the longest duration"),
    "stream-rate-nan": (scenario(ENGINE, stream("rate = nan\ncount = 10")), "rate nan"),
    "stream-rate-huge": (scenario(ENGINE, stream("rate = 1e9\ncount = 10")), "0 < rate"),
    "stream-cylinder-fraction": (scenario(ENGINE, stream("rate = 100\ncount = 10\n"
                                                         "cylinders = [1.5]")), "whole number"),
    "wait-1e9s": (scenario('kind = "wait"\nduration = "1e9s"'), "longer than the longest"),
    "wait-1e10s": (scenario('kind = "wait"\nduration = "1e10s"'), "beyond any duration"),
    "wait-nan": (scenario('kind = "wait"\nduration = "nan s"'), "not a number with a unit"),
    "waits-add-up": (scenario(*['kind = "wait"\nduration = "1000s"'] * 100),
                     "longer than the 24 h"),
    "interval-huge": (scenario(ENGINE, INJECT + '\nrepeat = 2\ninterval = "100000s"'),
                      "longer than the longest duration"),
    "deadline-huge": (scenario(INJECT, head='[defaults]\ndeadline = "1e6s"\n'),
                      "longer than the longest deadline"),
    "step-deadline-huge": (scenario(ENGINE, INJECT + '\nexpect = { deadline = "7200s" }'),
                           "longest deadline"),
    "during-huge": (scenario('kind = "count_frames"\nmessage = "VINJ_Status"\nduring = "7200s"\n'
                             "count = 1"), "longest window"),
    "within-huge": (scenario('kind = "expect_message"\nmessage = "VINJ_Status"\n'
                             'within = "1e6s"'), "longest window"),
    "cycle-1ns": (scenario(ENGINE + '\ncycle = "1ns"'), "shortest cycle"),
    "cycle-1000s": (scenario(ENGINE + '\ncycle = "1000s"'), "longest cycle"),
    "cylinder-fraction": (scenario(ENGINE, INJECT.replace("Cylinder = 1", "Cylinder = 1.5")),
                          "Cylinder = 1.5 is not a whole number"),
    "pulsetype-fraction": (scenario(ENGINE, INJECT.replace('PulseType = "MAIN"',
                                                           "PulseType = 2.5")),
                           "PulseType = 2.5 is not a whole number"),
    "firing-order-fraction": (scenario(ENGINE, cycle(order="[1.5, 2]")), "firing_order"),
    "sweep-step-fraction": (scenario(ENGINE, 'kind = "sweep"\nsignal = "Cylinder"\n'
                                     "range = { from = 1, to = 4, step = 0.5 }\n"
                                     'command = { PulseType = "MAIN", EnergizingTime = "1ms" }'),
                            "whole number"),
    "sweep-range-1e9": (scenario(ENGINE, 'kind = "sweep"\nsignal = "RailPressure"\n'
                                 "range = { from = 10, to = 3000, step = 1e-6 }\n"
                                 'command = { Cylinder = 1, PulseType = "MAIN", '
                                 'EnergizingTime = "1ms" }'),
                         "range has"),
    "sweep-values-20000": (scenario(ENGINE, 'kind = "sweep"\nsignal = "EnergizingTime"\n'
                                    "values = [" + ", ".join(["100"] * 20000) + "]\n"
                                    'command = { Cylinder = 1, PulseType = "MAIN" }'),
                           "at most 10000"),
    "energizing-redos": (scenario(ENGINE, INJECT.replace('"1ms"', '"' + "1" * 20000 + '!"')),
                         "is not a value for EnergizingTime"),
    "reference-redos": (scenario(ENGINE, 'label = "a"\n' + INJECT,
                                 INJECT + '\nexpect = { Quantity = { min = "@a*'
                                 + "1" * 20000 + '!" } }'), "is not @label"),
    "params-not-toml": (scenario('kind = "wait"\nduration = "1ms"',
                                 head='[device]\nparams = "notes.txt"\n'), "not valid TOML"),
    "params-bad-value": (scenario('kind = "wait"\nduration = "1ms"',
                                  head='[device]\nparams = "p.toml"\n'), "is not a number"),
    "params-missing": (scenario('kind = "wait"\nduration = "1ms"',
                                head='[device]\nparams = "nope.toml"\n'), "not found"),
    "tolerance-nan": (scenario('kind = "wait"\nduration = "1ms"',
                               head='[device]\ntolerance = "nan%"\n'), "relative tolerance"),
    "tolerance-5": (scenario('kind = "wait"\nduration = "1ms"', head="[device]\ntolerance = 5.0\n"),
                    "outside 0 to 20 %"),
    "seed-negative": (scenario('kind = "wait"\nduration = "1ms"', head="[device]\nseed = -1\n"),
                      "negative"),
    "injectors-1000": (scenario('kind = "wait"\nduration = "1ms"',
                                head="[device]\ninjectors = 1000\n"), "injectors = 1000"),
    "shot-memo-negative": (scenario('kind = "wait"\nduration = "1ms"',
                                    head="[device]\nshot_memo = -1\n"), "shot_memo = -1"),
    "shot-memo-fraction": (scenario('kind = "wait"\nduration = "1ms"',
                                    head="[device]\nshot_memo = 1.5\n"), "shot_memo"),
    "not-toml": ("[[steps]\nkind = ", "not valid TOML"),
    "binary": (bytes(range(256)) * 4, "cannot read"),
    "empty": ("", "no steps"),
    "steps-5": ("steps = 5\n", "must be an array of tables"),
    "steps-of-numbers": ("steps = [1, 2]\n", "a step must be a table"),
    "unknown-kind": (scenario('kind = "injct"'), "unknown step kind"),
    "raw-bad-hex": (scenario('kind = "raw"\nid = 256\ndata = "zz"'), "not hex bytes"),
    "raw-dlc-100": (scenario('kind = "raw"\nid = 256\ndata = "00"\ndlc = 100'), "dlc 100"),
    "only-on-unknown": (scenario('kind = "wait"\nduration = "1ms"\nonly_on = "nope"'),
                        "unknown python-can interface"),
    "raw-id-negative": (scenario('kind = "raw"\nid = -1\ndata = "00"'), "is not a CAN ID"),
    "raw-id-huge": (scenario('kind = "raw"\nid = 99999999999\ndata = "00"'), "not a CAN ID"),
    "raw-counter-99": (scenario(ENGINE, 'kind = "raw"\nmessage = "ECU_InjectionCmd"\n'
                                'Cylinder = 1\nPulseType = "MAIN"\nEnergizingTime = 100\n'
                                "counter = 99"), "4-bit alive counter"),
    "raw-crc-999": (scenario(ENGINE, 'kind = "raw"\nmessage = "ECU_InjectionCmd"\n'
                             'Cylinder = 1\nPulseType = "MAIN"\nEnergizingTime = 100\n'
                             "crc = 999"), "is not a byte"),
    "raw-100-bytes": (scenario('kind = "raw"\nid = 256\ndata = "' + "00" * 100 + '"'),
                      "do not fit a classic CAN frame"),
    "raw-signal-beyond-bits": (scenario(ENGINE, 'kind = "raw"\nmessage = "ECU_InjectionCmd"\n'
                                        'Cylinder = 99\nPulseType = "MAIN"\n'
                                        "EnergizingTime = 100"), "does not fit its 4 bits"),
    "count-frames-id-negative": (scenario('kind = "count_frames"\nid = -5\nduring = "10ms"\n'
                                          "count = 0"), "is not a CAN ID"),
    "dwell-beyond-start-delay": (scenario(ENGINE, cycle(speed="1", order="[1]").replace(
        '"800us" }', '"800us", dwell = "2s" }')), "beyond StartDelay's maximum"),
    "rel-inf": (scenario(ENGINE, INJECT + "\nexpect = { Quantity = { approx = 1, rel = inf } }"),
                "relative tolerance"),
}
for name, (text, expect) in SCENARIOS.items():
    files = {"s.toml": text, "notes.txt": "not a parameter file\n",
             "p.toml": '[parameters]\nnozzle_hole_diameter_m = "x"\n'}
    heavy = name.startswith(("deep", "big", "energizing-redos", "reference-redos", "sweep-"))
    case(f"scenario-check-{name}", "scenario check s.toml", files, code=1, expect=expect,
         sub=heavy)
# `scenario run` checks first: mistakes on stderr and a last line; exit status 2; nothing runs.
for name in ("speed-tiny", "cycles-1e9", "stream-count-1e9", "wait-1e9s", "repeat-1e9",
             "deep-array", "big-file", "params-not-toml", "cylinder-fraction"):
    text, expect = SCENARIOS[name]
    case(f"scenario-run-{name}", "scenario run s.toml --no-progress",
         {"s.toml": text, "notes.txt": "not a parameter file\n"}, code=2, expect=expect,
         lines=3 if name == "cycles-1e9" else 2,  # too many commands, and too long
         sub=name in ("cycles-1e9", "stream-count-1e9", "wait-1e9s", "deep-array", "big-file"))
case("scenario-check-missing", "scenario check nope.toml", code=1, expect="cannot read")
case("scenario-check-directory", "scenario check .", code=1, expect="cannot read")
case("scenario-check-bad-dbc", "scenario check s.toml --dbc bad.dbc",
     {"s.toml": scenario('kind = "wait"\nduration = "1ms"'), "bad.dbc": "garbage\n"},
     expect="not a readable DBC")
case("scenario-run-bad-dbc", "scenario run s.toml --dbc bad.dbc",
     {"s.toml": scenario('kind = "wait"\nduration = "1ms"'), "bad.dbc": bytes(range(256))},
     expect="not a readable DBC")
case("scenario-run-bad-interface", "scenario run s.toml --interface nope",
     {"s.toml": scenario('kind = "wait"\nduration = "1ms"')}, expect="not a python-can interface")
case("scenario-no-files", "scenario check", expect="required")
case("scenario-no-action", "scenario", expect="required")

# ------------------------------------------------------------------ log files

GOOD_LOG = lambda: mcap_bytes([("/can/rx", frame())])  # noqa: E731
LOGS = {
    "truncated-7": (lambda: GOOD_LOG()[:7], "shorter than the 8-byte MCAP magic"),
    "empty": (b"", "shorter than the 8-byte"),
    "random": (bytes((k * 131 + 7) % 256 for k in range(4096)), "not an MCAP file"),
    "text": (b"this is not a log at all\n", "not an MCAP file"),
    "null-shot": (shot_log(None), "expected a JSON object, got null"),
    "list-shot": (shot_log([1, 2]), "expected a JSON object"),
    "not-json": (shot_log(b"{not json"), "not JSON"),
    "deep-json": (shot_log(b"[" * 100_000 + b"]" * 100_000), "not JSON"),
    "hostile-chunk-length": (lambda: hostile_chunk(GOOD_LOG()),
                             "the Chunk record at byte 39 claims 4611686018427387904 bytes"),
}
for name, (data, expect) in LOGS.items():
    heavy = name == "deep-json"
    case(f"report-{name}", "report run.mcap", {"run.mcap": data}, expect=expect, sub=heavy)
    case(f"verify-{name}", "replay run.mcap --verify", {"run.mcap": data}, expect=expect,
         sub=heavy)
for name in ("truncated-7", "random", "null-shot", "hostile-chunk-length"):
    data, expect = LOGS[name]
    case(f"to-bus-{name}", "replay run.mcap --to-bus --as-fast-as-possible",
         {"run.mcap": data}, expect=expect if name != "null-shot" else "",
         code=2 if name != "null-shot" else 1, lines=1)

FULL_TRACE = {"start_time_ns": 5, "time_ns": [0, 1, 2], "voltage_mv": [1, 2, 3],
              "current_ma": [1, 2, 3], "armature_lift_nm": [0, 0, 0],
              "chamber_pressure_kpa": [1, 1, 1], "needle_lift_nm": [0, 0, 0],
              "injection_rate_mg_per_s": [0, 0, 0], "quantity_ug": [0, 0, 0]}
REPORT_RECORDS = {
    "command-string": ([("/injector/1/command", "x")], "expected a JSON object"),
    "command-status-5": ([("/injector/1/command", {"status": 5})], "status must be a string"),
    "result-latency-string": ([("/injector/1/result", {"status": "OK", "latency_us": "fast"})],
                              "latency_us must be a number"),
    "shot-huge": ([("/injector/1/shot", {"start_time_ns": 1, "quantity_mg": 1e308})],
                  "quantity_mg = 1e+308"),
    "shot-quantity-string": ([("/injector/1/shot", {"quantity_mg": "lots"})],
                             "quantity_mg must be a number"),
    "shot-nan": ([("/injector/1/shot", b'{"quantity_mg": NaN}')], "is not a finite number"),
    "trace-ragged": ([("/injector/1/shot", {"start_time_ns": 5, "has_trace": True}),
                      ("/injector/1/trace", dict(FULL_TRACE, voltage_mv=[1]))],
                     "different lengths"),
    "trace-partial": ([("/injector/1/shot", {"start_time_ns": 5, "has_trace": True}),
                       ("/injector/1/trace", {"start_time_ns": 5, "time_ns": [0, 1]})],
                      "the trace lacks"),
    "trace-strings": ([("/injector/1/shot", {"start_time_ns": 5, "has_trace": True}),
                       ("/injector/1/trace", {"start_time_ns": 5, "time_ns": ["a"]})],
                      "array of numbers"),
    "trace-no-start": ([("/injector/1/shot", {"has_trace": True})], "start_time_ns must be"),
    "status-null": ([("/device/status", None)], "expected a JSON object"),
    "log-stats-string": ([("/log/stats", {"dropped_total": "many"})], "must be an integer"),
}
for name, (messages, expect) in REPORT_RECORDS.items():
    case(f"report-{name}", "report run.mcap --html r.html",
         {"run.mcap": lambda m=messages: mcap_bytes(m)}, expect=expect)

VERIFY_RECORDS = {
    "no-inputs": ({"start_time_ns": 1, "result": {}}, "inputs must be a JSON object"),
    "inputs-list": ({"start_time_ns": 1, "inputs": [1], "result": {}}, "inputs must be"),
    "no-start": ({"inputs": {}, "result": {}}, "start_time_ns must be an integer"),
    "start-string": ({"start_time_ns": "1", "inputs": {}, "result": {}}, "start_time_ns"),
    "result-deep": ({"start_time_ns": 1, "inputs": {}, "result": json.loads(
        "[" * 50 + "]" * 50)}, "result must be a JSON object"),
    "trace-1e7-samples": ({"start_time_ns": 1, "inputs": {"energizing_time_s": 1e-3,
                                                          "rail_pressure_pa": 5e7,
                                                          "sample_interval_s": 1e-7,
                                                          "duration_s": 1.0}, "result": {}},
                          "more than the 1000000 re-run"),
    "inputs-deep": ({"start_time_ns": 1, "inputs": {"a": json.loads("[" * 50 + "]" * 50)},
                     "result": {}}, "nests deeper"),
}
for name, (record, expect) in VERIFY_RECORDS.items():
    case(f"verify-{name}", "replay run.mcap --verify", {"run.mcap": shot_log(record)},
         expect=expect)
case("verify-inputs-unusable", "replay run.mcap --verify",
     {"run.mcap": shot_log({"start_time_ns": 1, "inputs": {"energizing_time_s": "x"},
                            "result": {}})}, code=1, expect="", lines=0)
case("verify-parameters-not-number", "replay run.mcap --verify",
     {"run.mcap": lambda: mcap_bytes([("/injector/1/shot", {"start_time_ns": 1, "inputs": {},
                                                            "result": {}})],
                                     [("injector.1.parameters", {"x": "[not json"})])},
     expect="is not a number")
case("verify-trace-strings", "replay run.mcap --verify",
     {"run.mcap": lambda: mcap_bytes([("/injector/1/trace", {"start_time_ns": 1,
                                                             "time_ns": ["a"]})], PARAMS_META)},
     expect="array of integers")

FRAMES = {
    "rx-null": ([("/can/rx", None)], "expected a JSON object"),
    "rx-no-timestamp": ([("/can/rx", {"arbitration_id": 1, "dlc": 0, "data": []})],
                        "not a CAN frame"),
    "rx-data-999": ([("/can/rx", frame(data=[999]))], "not a CAN frame"),
    "rx-id-string": ([("/can/rx", frame(arbitration_id="x"))], "not a CAN frame"),
    "rx-timestamp-nan": ([("/can/rx", b'{"timestamp": NaN, "arbitration_id": 256, "dlc": 0, '
                                      b'"data": []}')], "not a finite number"),
    "rx-timestamp-string": ([("/can/rx", frame(timestamp="now"))], "not a CAN frame"),
}
for name, (messages, expect) in FRAMES.items():
    case(f"to-bus-{name}", "replay run.mcap --to-bus --as-fast-as-possible",
         {"run.mcap": device_log(messages)}, expect=expect)
case("to-bus-span-1e300", "replay run.mcap --to-bus",
     {"run.mcap": device_log([("/can/rx", frame(timestamp=1.0)),
                              ("/can/rx", frame(timestamp=1e300))])}, expect="more than the")

CAN_LOGS = {
    "log-bad-hex": ("run.log", "(1.0) vcan0 100#zz\n", "not a readable python-can log"),
    "log-span": ("run.log", "(1.0) vcan0 100#01\n(1e300) vcan0 100#02\n", "more than the"),
    "asc-bad": ("run.asc", "date Mon\nbase hex timestamps absolute\n  1.0 1 100 Rx d 8 zz\n",
                "not a readable python-can log"),
    "blf-garbage": ("run.blf", b"garbage\x00\x01", "not a readable python-can log"),
    "blf-random": ("run.blf", bytes((k * 97 + 3) % 256 for k in range(300)),
                   "not a readable python-can log"),
    "blf-truncated-header": ("run.blf", b"LOGG" + struct.pack("<I", 144) + b"\x00" * 20,
                             "not a readable python-can log"),
    "unknown-extension": ("run.xyz", "x", "unknown log format"),
    "missing": ("other.log", "", "No such file"),
}
for name, (fname, data, expect) in CAN_LOGS.items():
    argv = ["replay", "nope.log" if name == "missing" else fname, "--to-bus"]
    case(f"to-bus-{name}", argv, {fname: data}, expect=expect)
case("report-missing", "report nope.mcap", expect="No such file")
case("report-directory", "report .", expect="Is a directory")
case("verify-directory", "replay . --verify", expect="Is a directory")

# ------------------------------------------------------------------ arguments

SHOT = "shot --et 1ms --rail 500bar"
ARGUMENTS = {
    "shot-sample-1e-300s": (f"{SHOT} --sample 1e-300s", "beyond any duration"),
    "shot-sample-1s": (f"{SHOT} --sample 1s", "--sample 1 s is outside"),
    "shot-duration-1e-300s": (f"{SHOT} --duration 1e-300s", "beyond any duration"),
    "shot-duration-1e9s": (f"{SHOT} --duration 1e9s", "outside the model's range"),
    "shot-trace-1e7-samples": (f"{SHOT} --duration 1s --sample 0.1us --csv t.csv",
                               "more than the 1000000 allowed"),
    "shot-et-nan": ("shot --et nan --rail 500bar", "not a number with a unit"),
    "shot-et-inf": ("shot --et 1e400ms --rail 500bar", "not finite"),
    "shot-et-bare": ("shot --et 1 --rail 500bar", "has no unit"),
    "shot-et-parsec": ("shot --et 1parsec --rail 500bar", "unknown unit"),
    "shot-et-1e308s": ("shot --et 1e308s --rail 500bar", "beyond any duration"),
    "shot-et-negative": ("shot --et=-1ms --rail 500bar", "outside the model's range"),
    "shot-et-redos": (["shot", "--et", "1" * 20000 + "!", "--rail", "500bar"], "characters long"),
    "shot-rail-psi": ("shot --et 1ms --rail 500psi", "unknown unit"),
    "shot-rail-1e20bar": ("shot --et 1ms --rail 1e20bar", "beyond any pressure"),
    "shot-rail-negative": ("shot --et 1ms --rail=-1bar", "outside the model's range"),
    "shot-supply-nan": (f"{SHOT} --supply nan", "supply_voltage_v = nan"),
    "shot-fuel-inf": (f"{SHOT} --fuel-temp inf", "fuel_temperature_c = inf"),
    "shot-solver": (f"{SHOT} --solver bogus", "invalid choice"),
    "shot-missing-et": ("shot --rail 500bar", "required"),
    "map-range-1e300": ("map --et 1e-9s:1s:1e-9s", "at most 100000"),
    "map-range-inf": ("map --et 0s:1e9s:1e-12s", "at most 100000"),
    "map-step-0": ("map --rail 1bar:2bar:0bar", "STEP > 0"),
    "map-workers-0": ("map --workers 0", "at least 1"),
    "map-et-abc": ("map --et abc", "not a number with a unit"),
    "map-rail-5000bar": ("map --et 1ms,2ms --rail 5000bar", "outside the model's range"),
    "map-list-200000": (["map", "--et", ",".join(["1ms"] * 200_000)], "at most 100000"),
    "sensitivity-step-nan": ("sensitivity --step nan", "outside (0, 0.5)"),
    "sensitivity-step-big": ("sensitivity --step 0.7", "outside (0, 0.5)"),
    "sensitivity-et-huge": ("sensitivity --et 1e9s", "outside the model's range"),
    "validate-solver": ("validate --solver x", "invalid choice"),
    "calibrate-injector": ("calibrate --injector nope", "unknown injector preset"),
    "serve-injectors-0": ("serve --injectors 0 --duration 1s", "injectors = 0"),
    "serve-injectors-huge": ("serve --injectors 1000000000 --duration 1s", "allowed range"),
    "serve-tolerance-nan": ("serve --tolerance nan --duration 1s", "not finite"),
    "serve-tolerance-5": ("serve --tolerance 5 --duration 1s", "allowed range 0..0.2"),
    "serve-queue-negative": ("serve --queue-limit -1 --duration 1s", "queue_limit = -1"),
    "serve-workers-0": ("serve --workers 0 --duration 1s", "workers = 0"),
    "serve-shot-memo": ("serve --shot-memo many --duration 1s", "--shot-memo 'many'"),
    "serve-trace-1e-300s": ("serve --trace-interval 1e-300s --duration 1s", "beyond any"),
    "serve-interface": ("serve --interface nope --duration 1s", "is not one of"),
    "serve-bus-option": ("serve --bus-option x --duration 1s", "KEY=VALUE"),
    "serve-duration-unit": ("serve --duration 5", "has no unit"),
    "serve-duration-negative": ("serve --duration=-1s", "--duration -1 s: expected a duration > 0"),
    "serve-duration-0": ("serve --duration 0s", "expected a duration > 0"),
    "serve-bus-port": ("serve --interface udp_multicast --channel 239.74.163.2 --bus-option "
                       "port=99999 --duration 1s", "cannot open CAN interface 'udp_multicast' "
                       "channel '239.74.163.2': Port config must be inside 0-65535"),
    "serve-bus-option-type": ("serve --interface udp_multicast --channel 239.74.163.2 "
                              "--bus-option hop_limit=x --duration 1s",
                              "cannot open CAN interface 'udp_multicast' channel "
                              "'239.74.163.2': "),
    "serve-bus-unreachable": ("serve --interface udp_multicast --channel no-such-host.invalid "
                              "--duration 1s", "cannot open CAN interface 'udp_multicast' "
                              "channel 'no-such-host.invalid': "),
    "serve-bad-dbc": ("serve --dbc bad.dbc --duration 1s", "not a readable DBC"),
    "serve-log-nowhere": ("serve --log /nonexistent-dir/x.mcap --duration 1s", "cannot write"),
    "replay-rtol-nan": ("replay run.mcap --verify --rtol nan", "between 0 and 1"),
    "replay-rtol-negative": ("replay run.mcap --verify --rtol=-1", "between 0 and 1"),
    "replay-speed-0": ("replay run.mcap --to-bus --speed 0", "must be a number > 0"),
    "replay-speed-nan": ("replay run.mcap --to-bus --speed nan", "must be a number > 0"),
    "replay-speed-inf": ("replay run.mcap --to-bus --speed inf", "must be a number > 0"),
    "replay-speed-tiny": ("replay run.mcap --to-bus --speed 1e-300", "more than the"),
    "replay-wait-1e9": ("replay run.mcap --to-bus --wait 1e9", "--wait"),
    "replay-wait-nan": ("replay run.mcap --to-bus --wait nan", "--wait"),
    "replay-ids-text": ("replay run.mcap --to-bus --ids zz", "comma-separated frame IDs"),
    "replay-ids-huge": ("replay run.mcap --to-bus --ids 0x40000000", "is not a CAN ID"),
    "replay-bitrate-negative": ("replay run.mcap --to-bus --bitrate=-5", "is not a CAN bitrate"),
    "replay-bad-dbc": ("replay run.mcap --to-bus --dbc bad.dbc", "not a readable DBC"),
    "replay-no-mode": ("replay run.mcap", "required"),
    "unknown-command": ("bogus", "invalid choice"),
    "no-command": ("", "required"),
    "injectors-unknown-option": ("injectors --bogus", "unrecognized arguments"),
}
for name, (argv, expect) in ARGUMENTS.items():
    case(f"arg-{name}", argv, {"run.mcap": lambda: mcap_bytes([("/can/rx", frame(timestamp=1.0)),
                                                              ("/can/rx", frame(timestamp=2.0))],
                                                             [("vinjector.device", {})]),
                               "bad.dbc": "garbage\n"},
         # (map-list-200000 is in-process only: an 800 kB argument is beyond execve's limit)
         expect=expect,
         sub=name in ("shot-et-redos", "map-range-1e300", "shot-trace-1e7-samples"))


# --- study files (vinjector sweep) and map CSVs (calibrate --map, validate --map)
STUDY = """[study]
name = "t"
injector = "paper"
injectors = 4
seed = 1
[operating_points]
energizing_time = ["1ms"]
rail_pressure = ["800bar"]
[scatter]
nozzle_hole_diameter_m = { distribution = "normal", sigma = "1%" }
"""
STUDIES = {
    "unknown-parameter": (STUDY.replace("nozzle_hole_diameter_m =", "nozzle_hole_diam ="),
                          "study.toml:10: unknown parameter 'nozzle_hole_diam'"),
    "leaves-range": (STUDY.replace('sigma = "1%"', 'sigma = "90%"'), "leaving the parameter's"),
    "negative-count": (STUDY.replace("injectors = 4", "injectors = -4"), "study.toml:4:"),
    "unknown-preset": (STUDY.replace('"paper"', '"nope"'), "unknown injector preset 'nope'"),
    "bad-unit": (STUDY.replace('["1ms"]', '["1parsec"]'), "unknown unit 'parsec'"),
    "not-toml": ("x = [", "not valid TOML"),
    "nested": (nested(5000), "deeper than the 16 levels"),
    "big": ("# " + "x" * 2_000_000 + "\n", "more than the 1000000 allowed"),
}
for name, (text, expect) in STUDIES.items():
    case(f"study-{name}", "sweep study.toml --out out.parquet", {"study.toml": text},
         expect=expect)
case("study-missing", "sweep nope.toml --out out.parquet", expect="cannot read")
case("study-injectors-negative", "sweep study.toml --out out.parquet --injectors -1",
     {"study.toml": STUDY}, expect="--injectors -1")
MAP_HEADER = "rail_pressure_bar,energizing_time_us,quantity_mg\n"
MAPS = {
    "not-a-number": (MAP_HEADER + "800,abc,1\n", "map.csv:2: energizing_time_us = 'abc'"),
    "missing-column": ("rail_pressure_bar,quantity_mg\n800,1\n", "missing column"),
    "empty": ("", "empty"),
    "nan": (MAP_HEADER + "800,300,nan\n", "map.csv:2: quantity_mg = nan"),
    "out-of-range": (MAP_HEADER + "9000,300,1\n", "map.csv:2: rail_pressure_bar = 9000"),
    "negative": (MAP_HEADER + "800,-3,1\n", "map.csv:2: energizing_time_us = -3"),
    "binary": (bytes(range(256)) * 4, "map.csv"),
}
for name, (text, expect) in MAPS.items():
    case(f"map-csv-{name}-calibrate", "calibrate --map map.csv --out fitted.toml",
         {"map.csv": text}, expect=expect)
    case(f"map-csv-{name}-validate", "validate --map map.csv", {"map.csv": text},
         expect=expect)


# ------------------------------------------------------------------ the test


def _write_files(directory, files) -> None:
    for name, data in files.items():
        if callable(data):
            data = data()
        path = directory / name
        if isinstance(data, str):
            path.write_text(data, encoding="utf-8")
        else:
            path.write_bytes(data)


class _Timeout(BaseException):
    """Not an Exception: ``main``'s safety net must not turn it into an exit status."""


def _alarm(signum, frame):
    raise _Timeout


def _check(c: Case, code: int, out: str, err: str) -> None:
    assert "Traceback" not in err and "Traceback" not in out, err
    assert "internal error" not in err, err
    lines = err.splitlines()
    assert len(lines) == c.lines, f"stderr has {len(lines)} lines, expected {c.lines}:\n{err}"
    assert code == c.code, f"exit status {code}, expected {c.code}\nstdout: {out[-500:]}\n{err}"
    if c.expect:
        assert c.expect in out + err, f"{c.expect!r} not in:\n{out[-500:]}\n{err}"


@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_broken_input(c: Case, tmp_path, monkeypatch, capsys):
    _write_files(tmp_path, c.files)
    monkeypatch.chdir(tmp_path)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT_S)
    try:
        try:
            code = main(list(c.argv))
        except SystemExit as exc:  # argparse's usage errors
            code = exc.code
    except _Timeout:
        pytest.fail(f"{c.argv} ran longer than {TIME_LIMIT_S} s")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    out, err = capsys.readouterr()
    _check(c, code, out, err)
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - rss_before
    assert grown < MEMORY_LIMIT_BYTES, f"peak RSS grew by {grown / 2**20:.0f} MB"


SUBPROCESS_CASES = [c for c in CASES if c.sub]


def _cap_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


@pytest.mark.parametrize("c", SUBPROCESS_CASES, ids=[c.id for c in SUBPROCESS_CASES])
def test_broken_input_bounded_in_a_subprocess(c: Case, tmp_path):
    _write_files(tmp_path, c.files)
    env = dict(os.environ, VINJECTOR_TRACEBACK="1")  # a bug shows its traceback here
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "vinjector", *c.argv], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            preexec_fn=_cap_memory)
    try:
        out, err = proc.communicate(timeout=TIME_LIMIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"{c.argv} ran longer than {TIME_LIMIT_S} s")
    elapsed = time.monotonic() - t0
    _check(c, proc.returncode, out.decode(errors="replace"), err.decode(errors="replace"))
    assert elapsed < TIME_LIMIT_S


def test_the_corpus_covers_every_subcommand():
    from vinjector.cli import SUBCOMMANDS

    assert len(CASES) >= 100
    used = {c.argv[0] for c in CASES if c.argv}
    assert set(SUBCOMMANDS) <= used, set(SUBCOMMANDS) - used
    assert {"run", "check"} <= {c.argv[1] for c in CASES if c.argv[:1] == ["scenario"]
                                and len(c.argv) > 1}


def test_a_bug_is_one_line_with_exit_70_and_its_traceback_on_request(monkeypatch, capsys):
    # The safety net for what bad input should never cause: one line, exit status 70
    # (EX_SOFTWARE), and VINJECTOR_TRACEBACK=1 lets the traceback through for the report.
    import vinjector.cli.injectors as injectors

    def broken(args):
        raise KeyError("a bug")

    monkeypatch.setattr(injectors, "run", broken)  # main() builds its parser afresh
    monkeypatch.delenv("VINJECTOR_TRACEBACK", raising=False)
    assert main(["injectors"]) == 70
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error" in err and "KeyError" in err
    monkeypatch.setenv("VINJECTOR_TRACEBACK", "1")
    with pytest.raises(KeyError):
        main(["injectors"])
