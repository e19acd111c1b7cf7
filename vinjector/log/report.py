"""Review a log without Foxglove: statistics per injector, rejections, latency, and a
self-contained HTML page with plots (``vinjector report``)."""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vinjector.log import schema as S
from vinjector.log.reader import LogFile, LogRecordError, bad_record, require_dict

MAX_TRACES_PER_INJECTOR = 8
MAX_TRACE_FIGURES = 8  # injectors plotted, as many as a device has (the tables list all)


@dataclass
class InjectorSummary:
    injector: int
    shots: int = 0
    times_ns: list[int] = field(default_factory=list)
    quantity_mg: list[float] = field(default_factory=list)
    energizing_time_us: list[float] = field(default_factory=list)
    rail_pressure_bar: list[float] = field(default_factory=list)
    hydraulic_delay_us: list[float] = field(default_factory=list)
    injection_duration_us: list[float] = field(default_factory=list)
    not_injected: int = 0
    commands: Counter = field(default_factory=Counter)  # status -> count
    results: Counter = field(default_factory=Counter)
    latency_us: list[float] = field(default_factory=list)
    rejected: int = 0  # results with a rejection status (see ``analyse``)
    traces: list[tuple[str, dict[str, np.ndarray]]] = field(default_factory=list)
    _trace_keys: set = field(default_factory=set)


@dataclass
class LogReport:
    path: str
    complete: bool
    file_size: int
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    injectors: dict[int, InjectorSummary] = field(default_factory=dict)
    rejected: Counter = field(default_factory=Counter)  # (status, reason) -> count
    latency_us: list[float] = field(default_factory=list)
    frames_rx: int = 0
    frames_tx: int = 0
    status_messages: int = 0
    last_status: dict[str, Any] | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    log_stats: dict[str, Any] | None = None

    def injector(self, n: int) -> InjectorSummary:
        if n not in self.injectors:
            self.injectors[n] = InjectorSummary(n)
        return self.injectors[n]

    @property
    def duration_s(self) -> float:
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9

    def to_dict(self) -> dict[str, Any]:
        return {
            "file": self.path,
            "complete": self.complete,
            "file_size_bytes": self.file_size,
            "messages": self.messages,
            "duration_s": self.duration_s,
            "frames_rx": self.frames_rx,
            "frames_tx": self.frames_tx,
            "injectors": {
                str(n): {
                    "shots": s.shots,
                    "not_injected": s.not_injected,
                    "quantity_mg": stats(s.quantity_mg),
                    "hydraulic_delay_us": stats(s.hydraulic_delay_us),
                    "injection_duration_us": stats(s.injection_duration_us),
                    "commands": dict(s.commands),
                    "results": dict(s.results),
                    "rejected": s.rejected,
                    "latency_us": percentiles(s.latency_us),
                }
                for n, s in sorted(self.injectors.items())
            },
            "rejected": [
                {"status": st, "reason": reason, "count": c}
                for (st, reason), c in self.rejected.most_common()
            ],
            "latency_us": percentiles(self.latency_us),
            "last_status": self.last_status,
            "log_stats": self.log_stats,
        }


def stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()), "max": float(a.max())}


def percentiles(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"count": int(a.size), "p50": float(p50), "p90": float(p90), "p99": float(p99), "max": float(a.max())}


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


#: Numbers in a record beyond this magnitude are no measurement of an injector (1e15 us is
#: 30 years): the record is damaged, and plotting it would fail.
MAX_MAGNITUDE = 1e15


class _Record:
    """Typed access to one decoded message; a field of the wrong type is a ``LogRecordError``
    naming the topic, the log time and the field."""

    def __init__(self, path: str, m) -> None:
        self.path, self.m = path, m
        self.d = require_dict(path, m)

    def bad(self, what: str) -> LogRecordError:
        return bad_record(self.path, self.m, what)

    def number(self, key: str) -> float | None:
        v = self.d.get(key)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.bad(f"{key} must be a number, got {json.dumps(v)[:40]}")
        if not (math.isfinite(v) and abs(v) <= MAX_MAGNITUDE):
            raise self.bad(f"{key} = {v!r} is not a finite number of magnitude <= "
                           f"{MAX_MAGNITUDE:g}")
        return float(v)

    def integer(self, key: str, required: bool = False) -> int | None:
        v = self.d.get(key)
        if v is None and not required:
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.bad(f"{key} must be an integer, got {json.dumps(v)[:40]}")
        return v

    def text(self, key: str, default: str = "") -> str:
        v = self.d.get(key)
        if v is None:
            return default
        if not isinstance(v, str):
            raise self.bad(f"{key} must be a string, got {json.dumps(v)[:40]}")
        return v

    def trace(self) -> dict[str, np.ndarray]:
        """The trace arrays (SI), all of one length."""
        lengths = set()
        for field_ in S.TRACE_STORED:
            v = self.d.get(field_)
            if v is None:
                raise self.bad(f"the trace lacks {field_}")
            if not isinstance(v, list) or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                raise self.bad(f"{field_} must be an array of numbers")
            lengths.add(len(v))
        if len(lengths) > 1:
            raise self.bad(f"trace arrays of different lengths {sorted(lengths)}")
        arrays = S.trace_from_stored(self.d)
        if not all(np.all(np.abs(a) <= MAX_MAGNITUDE) for a in arrays.values()):
            raise self.bad(f"a trace value is beyond {MAX_MAGNITUDE:g}")
        return arrays


def _trace_label(et: float | None, p: float | None) -> str:
    parts = []
    if et is not None:
        parts.append(f"ET {et:.0f} us")
    if p is not None:
        parts.append(f"{p:.0f} bar")
    return ", ".join(parts) or "shot"


#: Result statuses that are not a rejection: the device's own count of
#: ``CommandsRejected`` leaves out exactly these (an injector fault is still a shot).
NOT_REJECTED = {"OK", "ACCEPTED", "INJECTOR_FAULT"}


def analyse(path: str | os.PathLike, progress: Callable[[int], None] | None = None) -> LogReport:
    """One pass over the log.

    Rejections are counted as the device counts them, by the status of each result it sent,
    whichever path decided it (decoding, the queue, or the simulation, which answers
    OUT_OF_RANGE for inputs beyond the model's range after the command was accepted). A
    rejected command whose result is not in the file (a log cut short) counts too, once.
    """
    log = LogFile(path)
    fspath = os.fspath(path)
    rep = LogReport(fspath, log.complete, os.path.getsize(path))
    rep.metadata = log.metadata
    waiting_traces: dict[tuple[int, int], str] = {}  # shot key -> label, trace wanted
    early_traces: dict[tuple[int, int], dict] = {}
    rejected_results: set[tuple[int | None, int | None]] = set()  # (rx time ns, counter)
    rejected_commands: dict[tuple[int | None, int | None], tuple[int | None, str, str]] = {}

    for m in log.messages(progress=progress):
        rep.messages += 1
        if rep.first_ns is None or m.log_time_ns < rep.first_ns:
            rep.first_ns = m.log_time_ns
        if rep.last_ns is None or m.log_time_ns > rep.last_ns:
            rep.last_ns = m.log_time_ns
        topic = m.topic
        if topic == S.TOPIC_RX:
            rep.frames_rx += 1
            continue
        if topic == S.TOPIC_TX:
            rep.frames_tx += 1
            continue
        parsed = S.parse_injector_topic(topic)
        known = (S.TOPIC_STATUS, S.TOPIC_LOG_STATS, S.TOPIC_COMMAND_UNASSIGNED,
                 S.TOPIC_RESULT_UNASSIGNED)
        if parsed is None and topic not in known:
            continue
        r = _Record(fspath, m)
        d = r.d
        if topic == S.TOPIC_STATUS:
            rep.status_messages += 1
            rep.last_status = d
            continue
        if topic == S.TOPIC_LOG_STATS:
            r.integer("dropped_total")
            rep.log_stats = d
            continue
        n, kind = parsed if parsed is not None else (None, topic.split("/")[1])
        inj = rep.injector(n) if n is not None else None
        if kind == "shot":
            inj.shots += 1
            inj.times_ns.append(m.log_time_ns)
            q, et = r.number("quantity_mg"), r.number("energizing_time_us")
            p = r.number("rail_pressure_bar")
            inj.quantity_mg.append(math.nan if q is None else q)
            inj.energizing_time_us.append(math.nan if not et else et)
            inj.rail_pressure_bar.append(math.nan if not p else p)
            if d.get("injected") is False:
                inj.not_injected += 1
            for key, out in (("hydraulic_delay_us", inj.hydraulic_delay_us),
                             ("injection_duration_us", inj.injection_duration_us)):
                v = r.number(key)
                if v is not None:
                    out.append(v)
            if d.get("has_trace") and len(inj.traces) + len(
                [k for k in waiting_traces if k[0] == n]
            ) < MAX_TRACES_PER_INJECTOR:
                label = _trace_label(et, p)
                tkey = (round(et or 0), round(p or 0))
                if tkey not in inj._trace_keys:
                    inj._trace_keys.add(tkey)
                    key = (n, r.integer("start_time_ns", required=True))
                    if key in early_traces:
                        inj.traces.append((label, early_traces.pop(key)))
                    else:
                        waiting_traces[key] = label
        elif kind == "trace":
            key = (n, r.integer("start_time_ns"))
            if key in waiting_traces:
                inj.traces.append((waiting_traces.pop(key), r.trace()))
            elif len(early_traces) < 64:
                early_traces[key] = r.trace()  # a trace seen before its shot (same log time)
        elif kind == "command":
            st = r.text("status", "?")
            if inj is not None:
                inj.commands[st] += 1
            if st not in NOT_REJECTED:
                ckey = (r.integer("time_ns"), r.integer("counter"))
                rejected_commands[ckey] = (n, st, r.text("reason"))
        elif kind == "result":
            st = r.text("status", "?")
            if inj is not None:
                inj.results[st] += 1
            if st not in NOT_REJECTED:
                rep.rejected[(st, r.text("reason"))] += 1
                if inj is not None:
                    inj.rejected += 1
                rejected_results.add((r.integer("rx_time_ns"), r.integer("cmd_counter")))
            lat = r.number("latency_us")
            if lat is not None:
                rep.latency_us.append(lat)
                if inj is not None:
                    inj.latency_us.append(lat)
    for ckey, (n, st, reason) in rejected_commands.items():
        if ckey not in rejected_results:  # its answer is not in the file
            rep.rejected[(st, reason)] += 1
            if n is not None:
                rep.injector(n).rejected += 1
    return rep


# ----------------------------------------------------------------------------- text


def _table(headers: list[str], rows: list[list[Any]]) -> str:
    def fmt(v: Any) -> str:
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}"
        return str(v)

    cells = [[fmt(v) for v in r] for r in rows]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join(lines)


def injector_rows(rep: LogReport) -> list[list[Any]]:
    rows = []
    for n, s in sorted(rep.injectors.items()):
        q = stats([v for v in s.quantity_mg if not math.isnan(v)]) or {}
        hd = stats(s.hydraulic_delay_us) or {}
        lat = percentiles(s.latency_us) or {}
        rows.append([n, s.shots, s.not_injected, q.get("mean"), q.get("std"), q.get("min"), q.get("max"),
                     hd.get("mean"), sum(s.commands.values()), s.rejected, lat.get("p99")])
    return rows


INJECTOR_HEADERS = ["injector", "shots", "not inj.", "q mean mg", "q std mg", "q min mg", "q max mg",
                    "HD mean us", "commands", "rejected", "lat p99 us"]


def rejected_rows(rep: LogReport, examples: int = 3) -> list[list[Any]]:
    by_status: dict[str, list[tuple[str, int]]] = defaultdict(list)
    for (st, reason), c in rep.rejected.items():
        by_status[st].append((reason, c))
    rows = []
    for st, reasons in sorted(by_status.items(), key=lambda kv: -sum(c for _, c in kv[1])):
        reasons.sort(key=lambda rc: -rc[1])
        total = sum(c for _, c in reasons)
        shown = "; ".join(f"{r or '(no reason)'} x{c}" for r, c in reasons[:examples])
        if len(reasons) > examples:
            shown += f"; ... {len(reasons) - examples} more reasons"
        rows.append([st, total, shown])
    return rows


def format_text(rep: LogReport) -> str:
    out = [
        f"{rep.path}: {rep.messages} messages, {rep.duration_s:.3f} s, {rep.file_size / 1e6:.2f} MB"
        + ("" if rep.complete else " (no summary: writer did not finish; read linearly)"),
        f"frames: {rep.frames_rx} received, {rep.frames_tx} sent; status messages: {rep.status_messages}",
        "",
        _table(INJECTOR_HEADERS, injector_rows(rep)) if rep.injectors else "no injector data",
        "",
    ]
    rej = rejected_rows(rep)
    out.append("rejected commands by reason:")
    out.append(_table(["status", "count", "reasons"], rej) if rej else "  none")
    out.append("")
    lat = percentiles(rep.latency_us)
    if lat:
        out.append(
            f"command-to-result latency (us): p50 {lat['p50']:.1f}  p90 {lat['p90']:.1f}  "
            f"p99 {lat['p99']:.1f}  max {lat['max']:.1f}  (n={lat['count']})"
        )
    else:
        out.append("command-to-result latency: no results with latency in the log")
    if rep.log_stats and rep.log_stats.get("dropped_total"):
        out.append(f"WARNING: the recorder dropped {rep.log_stats['dropped_total']} items: "
                   f"{rep.log_stats.get('dropped')}")
    return "\n".join(out)


# ----------------------------------------------------------------------------- HTML

TRACE_PANELS = (  # (SI signal, label, scale to plotted unit)
    ("voltage_v", "voltage [V]", 1.0),
    ("current_a", "current [A]", 1.0),
    ("armature_lift_m", "armature lift [um]", 1e6),
    ("chamber_pressure_pa", "control chamber pressure [bar]", 1e-5),
    ("needle_lift_m", "needle lift [um]", 1e6),
    ("injection_rate_kg_per_s", "injection rate [mg/ms]", 1e3),
    ("quantity_kg", "injected quantity [mg]", 1e6),
)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def figures(rep: LogReport) -> list[tuple[str, str]]:
    """(title, base64 PNG) of every plot."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out: list[tuple[str, str]] = []
    with_traces = [(n, s) for n, s in sorted(rep.injectors.items()) if s.traces]
    # One figure per injector, for at most MAX_TRACE_FIGURES (a damaged log can name
    # millions of injectors; each figure costs about a second).
    for n, s in with_traces[:MAX_TRACE_FIGURES]:
        fig, axes = plt.subplots(4, 2, figsize=(11, 11), sharex=True)
        flat = axes.ravel()
        for ax, (name, label, scale) in zip(flat, TRACE_PANELS):
            for tlabel, arrays in s.traces:
                ax.plot(arrays["time_s"] * 1e3, arrays[name] * scale, lw=1.1, label=tlabel)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        handles, labels = flat[0].get_legend_handles_labels()
        flat[-1].axis("off")
        flat[-1].legend(handles, labels, loc="center", title=f"injector {n}")
        for ax in axes[-1]:
            ax.set_xlabel("time from start of energizing [ms]")
        axes[-1][1].tick_params(labelbottom=True)
        fig.suptitle(f"Injector {n}: shot traces ({len(s.traces)} operating points)")
        fig.tight_layout()
        out.append((f"Injector {n}: traces", _png(fig)))

    if any(s.shots for s in rep.injectors.values()):
        fig, ax = plt.subplots(figsize=(11, 4))
        t0 = rep.first_ns or 0
        shooting = [(n, s) for n, s in sorted(rep.injectors.items()) if s.shots]
        for n, s in shooting[:MAX_TRACE_FIGURES]:
            if s.shots:
                ax.plot((np.asarray(s.times_ns) - t0) / 1e9, s.quantity_mg, ".", ms=4, label=f"injector {n}")
        ax.set_xlabel("time in log [s]")
        ax.set_ylabel("injected quantity [mg]")
        ax.grid(alpha=0.3)
        ax.legend()
        out.append(("Quantity over time", _png(fig)))

        fig, ax = plt.subplots(figsize=(11, 4))
        for n, s in shooting[:MAX_TRACE_FIGURES]:
            if s.shots:
                sc = ax.scatter(s.energizing_time_us, s.quantity_mg, c=s.rail_pressure_bar, s=12,
                                cmap="viridis", marker="os^vD<>p"[(n - 1) % 8], label=f"injector {n}")
        if "sc" in locals():
            fig.colorbar(sc, ax=ax, label="rail pressure [bar]")
        ax.set_xlabel("energizing time [us]")
        ax.set_ylabel("injected quantity [mg]")
        ax.grid(alpha=0.3)
        ax.legend()
        out.append(("Quantity over energizing time", _png(fig)))

    if rep.latency_us:
        fig, ax = plt.subplots(figsize=(11, 4))
        lat = np.asarray(rep.latency_us)
        ax.hist(lat, bins=min(100, max(10, lat.size // 20)), color="tab:blue")
        p = percentiles(rep.latency_us)
        for key, style in (("p50", "--"), ("p99", ":")):
            ax.axvline(p[key], color="k", ls=style, label=f"{key} {p[key]:.0f} us")
        ax.set_xlabel("command-to-result latency [us]")
        ax.set_ylabel("results")
        ax.set_yscale("log")
        ax.legend()
        out.append(("Latency histogram", _png(fig)))
    return out


def _html_table(headers: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return "-"
        return f"{v:.3f}" if isinstance(v, float) else html.escape(str(v))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def format_html(rep: LogReport) -> str:
    from vinjector import __version__

    meta_rows = []
    for name in ("vinjector", "vinjector.device"):
        for k, v in rep.metadata.get(name, {}).items():
            if k in ("argv",):
                continue
            meta_rows.append([name, k, v if len(v) < 200 else v[:200] + "..."])
    lat = percentiles(rep.latency_us)
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>vinjector report: {html.escape(os.path.basename(rep.path))}</title>",
        "<style>body{font-family:sans-serif;margin:2em;max-width:1200px}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
        "text-align:right}th{background:#eee}td:last-child{text-align:left}"
        "img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}.warn{color:#b00}</style></head><body>",
        f"<h1>vinjector report: {html.escape(os.path.basename(rep.path))}</h1>",
        f"<p>{rep.messages} messages over {rep.duration_s:.3f} s, {rep.file_size / 1e6:.2f} MB; "
        f"{rep.frames_rx} frames received, {rep.frames_tx} sent."
        + ("" if rep.complete else " <span class='warn'>The file has no summary (the writer did not "
           "finish); it was read linearly.</span>") + "</p>",
        "<h2>Injectors</h2>",
        _html_table(INJECTOR_HEADERS, injector_rows(rep)) if rep.injectors else "<p>No injector data.</p>",
        "<h2>Rejected commands</h2>",
        _html_table(["status", "count", "reasons"], rejected_rows(rep)) if rep.rejected else "<p>None.</p>",
        "<h2>Latency</h2>",
        _html_table(["count", "p50 us", "p90 us", "p99 us", "max us"],
                    [[lat["count"], lat["p50"], lat["p90"], lat["p99"], lat["max"]]]) if lat
        else "<p>No results with latency.</p>",
    ]
    if rep.log_stats and rep.log_stats.get("dropped_total"):
        parts.append(f"<p class='warn'>The recorder dropped {rep.log_stats['dropped_total']} items: "
                     f"{html.escape(str(rep.log_stats.get('dropped')))}</p>")
    parts.append("<h2>Plots</h2>")
    for title, png in figures(rep):
        parts.append(f"<h3>{html.escape(title)}</h3><img alt='{html.escape(title)}' "
                     f"src='data:image/png;base64,{png}'>")
    if meta_rows:
        parts += ["<h2>Run</h2>", _html_table(["record", "key", "value"], meta_rows)]
    parts.append(f"<p><small>vinjector {__version__}</small></p></body></html>")
    return "\n".join(parts)
