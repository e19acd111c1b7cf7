"""The writer's compact items and compiled trace encoding give the same file content as
the plain paths they replace."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vinjector import default_parameters, simulate_shot
from vinjector.log import schema as S
from vinjector.log.sink import ParamsTracker, compact_shot, expand_shot, shot_item
from vinjector.log.trace_codec import trace_messages
from vinjector.log.trace_codec import int_list_json, int_lists_json
from vinjector.log.trace_stage import recompute


def test_int_lists_json_is_json_dumps():
    rng = np.random.default_rng(3)
    rows = rng.integers(-10**12, 10**12, (8, 333))
    rows[0, :3] = [0, np.iinfo(np.int64).min, np.iinfo(np.int64).max]
    assert int_lists_json(rows) == [json.dumps(r, separators=(",", ":")).encode()
                                    for r in rows.tolist()]
    assert int_list_json(np.array([], dtype=np.int64)) == b"[]"


def test_trace_message_is_what_json_writes():
    shot = simulate_shot(700e-6, 900e5, sample_interval_s=10e-6)
    trace = np.stack([getattr(shot.trace, n) for n in S.TRACE_SIGNALS])
    trace[3, 5] = np.nan   # non-finite: stored as 0 and counted
    (kind, t, payload), = trace_messages(2, 123, 456, trace)
    msg = json.loads(payload)
    expected = {"injector": 2, "start_time_ns": 456, "sample_count": trace.shape[1],
                "nonfinite_samples": 1}
    for name in S.TRACE_SIGNALS:
        expected[S.TRACE_FIELDS[name][0]] = S.trace_to_stored(name, trace[S.TRACE_SIGNALS.index(name)])
    assert kind == "trace" and t == 123 and msg == expected
    assert payload == S.dumps(expected)


def test_recomputed_trace_is_simulate_shots_bit_for_bit():
    params = default_parameters()
    bare = simulate_shot(900e-6, 1200e5, params)
    again = recompute(params, bare.inputs, bare.to_dict(), 10e-6)
    direct = simulate_shot(900e-6, 1200e5, params, sample_interval_s=10e-6).trace
    assert np.array_equal(again, np.stack([getattr(direct, n) for n in S.TRACE_SIGNALS]))
    wrong = dict(bare.to_dict(), quantity_mg=bare.quantity_mg + 1e-9)
    assert recompute(params, bare.inputs, wrong, 10e-6) is None


def test_compact_shot_expands_to_the_plain_item():
    for trace_s, recompute_s in ((None, 10e-6), (10e-6, None), (None, None)):
        r = simulate_shot(500e-6, 700e5, sample_interval_s=trace_s)
        compact = compact_shot(1, 3, 99, r, ParamsTracker(), recompute_s)
        plain = shot_item(1, 3, 99, r, ParamsTracker(), recompute_trace_s=recompute_s)
        expanded = expand_shot(compact)
        assert expanded[:5] == plain[:5] and expanded[6] == plain[6]
        if isinstance(plain[5], np.ndarray):
            assert np.array_equal(expanded[5], plain[5])
        else:
            assert expanded[5] == plain[5]


def test_the_trace_memo_gives_the_re_runs_own_trace_and_checks_each_summary():
    from vinjector.log.trace_stage import TraceMemo

    params = default_parameters()
    shots = [simulate_shot(et, 900e5, params) for et in (600e-6, 800e-6)]
    memo = TraceMemo(size=1)
    for shot in shots + shots[:1]:       # the second pushes the first out: three re-runs
        kept = memo.trace(1, params, shot.inputs, shot.to_dict(), 10e-6)
        assert np.array_equal(kept, recompute(params, shot.inputs, shot.to_dict(), 10e-6))
    assert memo.hits == 0
    first = shots[0]
    again = memo.trace(1, params, first.inputs, first.to_dict(), 10e-6)
    assert memo.hits == 1
    assert np.array_equal(again, recompute(params, first.inputs, first.to_dict(), 10e-6))
    # a kept re-run is checked against this shot's logged summary, as a fresh one is
    wrong = dict(first.to_dict(), quantity_mg=first.quantity_mg + 1e-9)
    assert memo.trace(1, params, first.inputs, wrong, 10e-6) is None and memo.hits == 2
    # another interval, another injector, or new parameters: re-run
    memo.trace(1, params, first.inputs, first.to_dict(), 20e-6)
    memo.trace(2, params, first.inputs, first.to_dict(), 10e-6)
    assert memo.hits == 2
    other = params.replace(nozzle_hole_diameter_m=params.nozzle_hole_diameter_m * 1.01)
    memo.forget(1)
    assert memo.trace(1, other, first.inputs, first.to_dict(), 20e-6) is None   # new physics
    assert memo.hits == 2
    # none kept: every trace re-run
    none = TraceMemo(size=0)
    none.trace(1, params, first.inputs, first.to_dict(), 10e-6)
    none.trace(1, params, first.inputs, first.to_dict(), 10e-6)
    assert none.hits == 0


def test_a_virtual_run_logs_the_same_with_and_without_the_trace_memo(tmp_path):
    """A scripted engine cycle repeats its shots: the file is the same message for message
    whether the trace stage re-runs every shot or keeps them."""
    import textwrap

    from mcap.reader import make_reader

    from vinjector.log import McapRecorder
    from vinjector.scenario import parse_text, run_scenario

    text = textwrap.dedent("""\
        [scenario]
        name = "cycles"
        [device]
        injectors = 2
        [[steps]]
        kind = "engine_state"
        RailPressure = "600bar"
        [[steps]]
        kind = "engine_cycle"
        firing_order = [1, 2]
        speed = "2000rpm"
        cycles = 20
        pattern = [{ PulseType = "PILOT1", EnergizingTime = "250us" },
                   { PulseType = "MAIN", EnergizingTime = "700us", dwell = "1ms" }]
        expect = { Status = "OK" }
        """)
    contents = []
    for memo in (64, 0):
        scenario, mistakes = parse_text(text)
        assert not mistakes
        path = tmp_path / f"memo-{memo}.mcap"
        recorder = McapRecorder(path, trace_memo=memo)
        try:
            assert run_scenario(scenario, recorder=recorder).passed
        finally:
            assert not recorder.close()
        with path.open("rb") as fh:
            reader = make_reader(fh)
            contents.append(sorted((c.topic, m.log_time, bytes(m.data))
                                   for _s, c, m in reader.iter_messages()))
    kept, none = contents
    assert sum(1 for m in kept if m[0].endswith("/trace")) == 80
    assert kept == none
    with pytest.raises(ValueError, match="trace_memo must be a whole number 0..100000"):
        McapRecorder(tmp_path / "x.mcap", trace_memo=-1)
