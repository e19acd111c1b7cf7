"""The writer's compact items and compiled trace encoding give the same file content as
the plain paths they replace."""

from __future__ import annotations

import json

import numpy as np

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
