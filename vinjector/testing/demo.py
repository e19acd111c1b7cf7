"""The built-in ECU demo behind ``vinjector serve --demo``.

A device and an ``EcuClient`` on a private in-process ``virtual`` bus: the ECU sends its
engine state cyclically and, at two operating points, the pulses of one firing to each
cylinder in firing order 1-3-4-2, then one command that breaks the contract on purpose.
Every command's answer is collected into a report (``run_demo``) that ``format_table``
prints. By default both run in virtual time (``vinjector.clock``): the same table on every
run and every machine, answer times included; ``clock="wall"`` runs on the host's clock.

The pulses are those an ECU sends a passenger-car injector (the device's default preset):
at idle a pilot of about 1 mg and a main of about 10 mg at 400 bar; at part load a main of
about 25 mg and a close-coupled post (after-injection, which burns soot down) of about
2 mg at 1200 bar. Four pulses per cylinder in all.
"""

from __future__ import annotations

import time
import uuid
from typing import Any

# (name, rail pressure bar, engine speed rpm, pulses); a pulse is (type, energizing time
# us, dwell us: the gap from the previous pulse's end of energizing to its start).
OPERATING_POINTS = (
    ("idle", 400.0, 800.0, (("PILOT1", 280, 0), ("MAIN", 600, 800))),
    ("part load", 1200.0, 2000.0, (("MAIN", 800, 0), ("POST1", 240, 600))),
)
FIRING_ORDER = (1, 3, 4, 2)


def start_delays_us(pulses) -> list[tuple[str, int, int]]:
    """``(type, energizing time, dwell)`` -> ``(type, energizing time, StartDelay)``: each
    pulse starts ``dwell`` after the previous one's energizing ended."""
    out, end = [], None
    for pulse, et, dwell in pulses:
        start = dwell if end is None else end + dwell
        out.append((pulse, et, start))
        end = start + et
    return out


def run_demo(injectors: int = 4, timing: str = "realtime", recorder=None,
             clock: str = "virtual", **device_kwargs: Any) -> dict[str, Any]:
    """Run the demo; returns ``{"rows": [...], "status": {...}, "ok": bool, ...}``."""
    from vinjector.device import Device
    from vinjector.testing.ecu import EcuClient

    channel = f"vinjector-demo-{uuid.uuid4().hex[:8]}"
    rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    with Device(interface="virtual", channel=channel, injectors=injectors, timing=timing,
                recorder=recorder, clock=clock, **device_kwargs) as device, \
            EcuClient(interface="virtual", channel=channel, clock=device.clock) as ecu:
        startup_s = time.perf_counter() - t_start
        first = True
        for point, rail, rpm, pulses in OPERATING_POINTS:
            if first:
                ecu.start_engine_state(rail, rpm)
                first = False
            else:
                ecu.update_engine_state(rail, rpm)
            ecu.sleep(0.03)           # a few engine-state cycles at the new point
            for cyl in FIRING_ORDER[:injectors] if injectors >= 4 else range(1, injectors + 1):
                sent = []
                for pulse, et, sd in start_delays_us(pulses):
                    sent.append((pulse, et, sd, ecu.send_command(cyl, pulse, et, sd)))
                for pulse, et, sd, handle in sent:
                    result = ecu.await_result(handle, timeout=2.0)
                    rows.append(_row(point, rail, rpm, cyl, pulse, et, sd, result, "OK"))
        # One command outside the contract: energizing time 25 ms (allowed 0..20 ms).
        handle = ecu.send_command(1, "MAIN", 25000, 0, check=False)
        result = ecu.await_result(handle, timeout=2.0)
        _, rail, rpm, _ = OPERATING_POINTS[-1]
        rows.append(_row("outside the contract", rail, rpm, 1, "MAIN", 25000, 0, result,
                         "OUT_OF_RANGE"))
        status = ecu.await_status(timeout=1.0)
        stats = device.stats()
        injector = device.describe_injectors()
        e2e_errors = list(ecu.e2e_errors)
    ok = all(r["status"] == r["expected"] for r in rows) and not e2e_errors
    return {
        "rows": rows,
        "status": dict(status.signals),
        "commands_sent": len(rows),
        "results_received": len(rows),
        "device_results_sent": stats.results_sent,
        "e2e_errors": e2e_errors,
        "timing": timing,
        "clock": clock,
        "simulated_s": round(device.clock.now_s(), 6) if clock == "virtual" else None,
        "injectors": injectors,
        "injector": injector,
        "startup_s": round(startup_s, 3),
        "elapsed_s": round(time.perf_counter() - t_start, 3),
        "ok": ok,
    }


def _row(point, rail, rpm, cyl, pulse, et, sd, result, expected) -> dict[str, Any]:
    return {
        "operating_point": point,
        "rail_pressure_bar": rail, "engine_speed_rpm": rpm, "cylinder": cyl, "pulse": pulse,
        "energizing_time_us": et, "start_delay_us": sd, "status": result.status.name,
        "expected": expected, "quantity_mg": result.quantity_mg,
        "hydraulic_delay_us": result.hydraulic_delay_us,
        "injection_duration_us": result.injection_duration_us,
        "answer_ms": None if result.latency_s is None else round(result.latency_s * 1e3, 2),
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a fixed-width text table, one block per operating point, with a
    summary."""
    head = ("cyl", "pulse", "ET us", "start us", "status", "quantity mg", "hyd.delay us",
            "duration us", "answer ms")
    right = {0, 2, 3, 5, 6, 7, 8}

    def cells(r) -> tuple[str, ...]:
        return (str(r["cylinder"]), r["pulse"], str(r["energizing_time_us"]),
                str(r["start_delay_us"]), r["status"], f"{r['quantity_mg']:.2f}",
                "-" if r["hydraulic_delay_us"] is None else str(r["hydraulic_delay_us"]),
                "-" if r["injection_duration_us"] is None else str(r["injection_duration_us"]),
                "-" if r["answer_ms"] is None else f"{r['answer_ms']:.2f}")

    rows = report["rows"]
    widths = [max(len(h), *(len(cells(r)[i]) for r in rows)) for i, h in enumerate(head)]

    def fmt(c) -> str:
        return "  ".join(x.rjust(w) if i in right else x.ljust(w)
                         for i, (x, w) in enumerate(zip(c, widths))).rstrip()

    out = [f"vinjector demo: {report['injectors']} injectors ({report.get('injector', '')}), "
           f"timing {report['timing']}, ECU and device on an in-process virtual CAN bus"
           + (", in virtual time" if report.get("clock") == "virtual" else
              ", on the wall clock"),
           "(start us = StartDelay: from the command's reception to start of energizing)"]
    point = None
    for r in rows:
        key = (r.get("operating_point"), r["rail_pressure_bar"], r["engine_speed_rpm"])
        if key != point:
            point = key
            pulses = " + ".join(dict.fromkeys(x["pulse"] for x in rows
                                              if x.get("operating_point") == key[0]
                                              and x["expected"] == "OK"))
            title = f"{key[0]}: " if key[0] else ""
            out += ["", f"{title}{key[1]:.0f} bar, {key[2]:.0f} rpm"
                    + (f", {pulses}" if pulses else ""), fmt(head),
                    fmt(["-" * w for w in widths])]
        out.append(fmt(cells(r)))
    st = report["status"]
    out += ["",
            f"{report['commands_sent']} commands sent, {report['results_received']} answered "
            f"(each exactly once; the last one is out of range on purpose).",
            f"VINJ_Status: {st['DeviceState']}, {st['ShotsSimulated']} shots simulated, "
            f"{st['CommandsRejected']} rejected, {st['Overruns']} overload, worst latency "
            f"{st['WorstLatency']} us.",
            f"Start-up {report['startup_s']:.2f} s, whole demo {report['elapsed_s']:.2f} s"
            + (f" ({report['simulated_s']:.3f} s of virtual time). "
               if report.get("simulated_s") is not None else ". ")
            + ("All answers as expected." if report["ok"] else "UNEXPECTED ANSWERS (see status)."),
            ]
    if report["startup_s"] > 3:
        out.append("(The first run compiles the model with numba; later runs start in about "
                   "a second.)")
    if report["e2e_errors"]:
        out.append("E2E errors: " + "; ".join(report["e2e_errors"]))
    return "\n".join(out)
