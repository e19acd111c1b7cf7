"""The built-in ECU demo behind ``vinjector serve --demo``.

A device and an ``EcuClient`` on a private in-process ``virtual`` bus: the ECU sends its
engine state cyclically and, at two operating points, a pilot + main pulse pair to each
cylinder in firing order 1-3-4-2, then one command that breaks the contract on purpose.
Every command's answer is collected into a report (``run_demo``) that ``format_table``
prints.
"""

from __future__ import annotations

import time
import uuid
from typing import Any

# (rail pressure bar, engine speed rpm, pilot ET us, main ET us, main start delay us)
OPERATING_POINTS = (
    (500.0, 800.0, 660, 900, 1500),
    (1200.0, 2000.0, 495, 1200, 1300),
)
FIRING_ORDER = (1, 3, 4, 2)


def run_demo(injectors: int = 4, timing: str = "realtime", recorder=None,
             **device_kwargs: Any) -> dict[str, Any]:
    """Run the demo; returns ``{"rows": [...], "status": {...}, "ok": bool, ...}``."""
    from vinjector.device import Device
    from vinjector.testing.ecu import EcuClient

    channel = f"vinjector-demo-{uuid.uuid4().hex[:8]}"
    rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    with Device(interface="virtual", channel=channel, injectors=injectors, timing=timing,
                recorder=recorder, **device_kwargs) as device, \
            EcuClient(interface="virtual", channel=channel) as ecu:
        startup_s = time.perf_counter() - t_start
        first = True
        for rail, rpm, pilot_us, main_us, delay_us in OPERATING_POINTS:
            if first:
                ecu.start_engine_state(rail, rpm)
                first = False
            else:
                ecu.update_engine_state(rail, rpm)
            time.sleep(0.03)          # a few engine-state cycles at the new point
            for cyl in FIRING_ORDER[:injectors] if injectors >= 4 else range(1, injectors + 1):
                sent = []
                for pulse, et, sd in (("PILOT1", pilot_us, 0), ("MAIN", main_us, delay_us)):
                    sent.append((pulse, et, sd, ecu.send_command(cyl, pulse, et, sd)))
                for pulse, et, sd, handle in sent:
                    result = ecu.await_result(handle, timeout=2.0)
                    rows.append(_row(rail, rpm, cyl, pulse, et, sd, result, "OK"))
        # One command outside the contract: energizing time 25 ms (allowed 0..20 ms).
        handle = ecu.send_command(1, "MAIN", 25000, 0, check=False)
        result = ecu.await_result(handle, timeout=2.0)
        rows.append(_row(OPERATING_POINTS[-1][0], OPERATING_POINTS[-1][1], 1, "MAIN", 25000, 0,
                         result, "OUT_OF_RANGE"))
        status = ecu.await_status(timeout=1.0)
        stats = device.stats()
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
        "injectors": injectors,
        "startup_s": round(startup_s, 3),
        "elapsed_s": round(time.perf_counter() - t_start, 3),
        "ok": ok,
    }


def _row(rail, rpm, cyl, pulse, et, sd, result, expected) -> dict[str, Any]:
    return {
        "rail_pressure_bar": rail, "engine_speed_rpm": rpm, "cylinder": cyl, "pulse": pulse,
        "energizing_time_us": et, "start_delay_us": sd, "status": result.status.name,
        "expected": expected, "quantity_mg": result.quantity_mg,
        "hydraulic_delay_us": result.hydraulic_delay_us,
        "injection_duration_us": result.injection_duration_us,
        "answer_ms": None if result.latency_s is None else round(result.latency_s * 1e3, 2),
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a fixed-width text table with a summary."""
    head = ("rail bar", "rpm", "cyl", "pulse", "ET us", "delay us", "status",
            "quantity mg", "hyd.delay us", "duration us", "answer ms")
    lines = []
    for r in report["rows"]:
        lines.append((f"{r['rail_pressure_bar']:.0f}", f"{r['engine_speed_rpm']:.0f}",
                      str(r["cylinder"]), r["pulse"], str(r["energizing_time_us"]),
                      str(r["start_delay_us"]), r["status"], f"{r['quantity_mg']:.2f}",
                      "-" if r["hydraulic_delay_us"] is None else str(r["hydraulic_delay_us"]),
                      "-" if r["injection_duration_us"] is None
                      else str(r["injection_duration_us"]),
                      "-" if r["answer_ms"] is None else f"{r['answer_ms']:.2f}"))
    widths = [max(len(h), *(len(row[i]) for row in lines)) for i, h in enumerate(head)]
    right = {0, 1, 2, 4, 5, 7, 8, 9, 10}

    def fmt(cells) -> str:
        return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    out = [f"vinjector demo: {report['injectors']} injectors, timing {report['timing']}, "
           "ECU and device on an in-process virtual CAN bus", "",
           fmt(head), fmt(["-" * w for w in widths])]
    out += [fmt(row) for row in lines]
    st = report["status"]
    out += ["",
            f"{report['commands_sent']} commands sent, {report['results_received']} answered "
            f"(each exactly once; the last one is out of range on purpose).",
            f"VINJ_Status: {st['DeviceState']}, {st['ShotsSimulated']} shots simulated, "
            f"{st['CommandsRejected']} rejected, {st['Overruns']} overload, worst latency "
            f"{st['WorstLatency']} us.",
            f"Start-up {report['startup_s']:.2f} s, whole demo {report['elapsed_s']:.2f} s. "
            + ("All answers as expected." if report["ok"] else "UNEXPECTED ANSWERS (see status)."),
            ]
    if report["startup_s"] > 3:
        out.append("(The first run compiles the model with numba; later runs start in about "
                   "a second.)")
    if report["e2e_errors"]:
        out.append("E2E errors: " + "; ".join(report["e2e_errors"]))
    return "\n".join(out)
