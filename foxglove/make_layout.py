"""Write foxglove/vinjector-layout.json: the Foxglove layout for vinjector logs.

    .venv/bin/python foxglove/make_layout.py [--injectors 4]

Tab "Overview": quantity, hydraulic delay and injection duration per shot, command-to-result
latency, device state and rejections over the whole run (time-series plots, synced).
Tabs "Injector N": the shot at the playhead of injector N, plotted against its own time
axis (Plot panel, x-axis "Message path" on /injector/N/trace.time_ns[:], current message):
current and voltage, armature and needle lift, control-chamber pressure, injection rate
and quantity -- the paper's Figs. 3-8 for whichever shot the playhead is on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

COLORS = ["#4e98e2", "#f5774d", "#61cbff", "#b16ce0", "#5cc56a", "#e5c454", "#e05c8a", "#8a8a8a"]


class Layout:
    def __init__(self) -> None:
        self.config: dict[str, dict] = {}
        self._n = 0

    def panel(self, kind: str, config: dict) -> str:
        self._n += 1
        pid = f"{kind}!vinj{self._n:02d}"
        self.config[pid] = config
        return pid

    def time_plot(self, title: str, series: list[tuple[str, str]]) -> str:
        return self.panel("Plot", {
            "foxglovePanelTitle": title,
            "paths": [{"value": v, "enabled": True, "timestampMethod": "receiveTime", "label": label,
                       "color": COLORS[i % len(COLORS)], "showLine": False}
                      for i, (v, label) in enumerate(series)],
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
            "legendDisplay": "floating", "showPlotValuesInLegend": False, "isSynced": True,
            "xAxisVal": "timestamp", "sidebarDimension": 240,
        })

    def trace_plot(self, injector: int, title: str, series: list[tuple[str, str]]) -> str:
        topic = f"/injector/{injector}/trace"
        return self.panel("Plot", {
            "foxglovePanelTitle": title,
            "paths": [{"value": f"{topic}.{field}[:]", "enabled": True, "timestampMethod": "receiveTime",
                       "label": label, "color": COLORS[i % len(COLORS)], "showLine": True}
                      for i, (field, label) in enumerate(series)],
            "xAxisVal": "currentCustom",
            "xAxisPath": {"value": f"{topic}.time_ns[:]", "enabled": True},
            "xAxisLabel": "ns from start of energizing",
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
            "legendDisplay": "floating", "showPlotValuesInLegend": True, "isSynced": False,
            "sidebarDimension": 240,
        })


def split(first, second, direction: str, pct: float = 50) -> dict:
    return {"first": first, "second": second, "direction": direction, "splitPercentage": pct}


def stack(items: list, direction: str = "column"):
    """Evenly split a list of panels/trees."""
    if len(items) == 1:
        return items[0]
    return split(items[0], stack(items[1:], direction), direction, 100 / len(items))


def build(injectors: int) -> dict:
    lay = Layout()
    inj = range(1, injectors + 1)
    overview = split(
        stack([
            lay.time_plot("Quantity per shot [mg]",
                          [(f"/injector/{n}/shot.quantity_mg", f"injector {n}") for n in inj]),
            lay.time_plot("Hydraulic delay [us]",
                          [(f"/injector/{n}/shot.hydraulic_delay_us", f"injector {n}") for n in inj]),
            lay.time_plot("Injection duration [us]",
                          [(f"/injector/{n}/shot.injection_duration_us", f"injector {n}") for n in inj]),
            lay.time_plot("Command-to-result latency [us]",
                          [(f"/injector/{n}/result.latency_us", f"injector {n}") for n in inj]),
        ]),
        stack([
            lay.panel("StateTransitions", {
                "foxglovePanelTitle": "Device state and command status",
                "paths": [{"value": "/device/status.DeviceState", "timestampMethod": "receiveTime",
                           "label": "device state"}]
                + [{"value": f"/injector/{n}/command.status", "timestampMethod": "receiveTime",
                    "label": f"injector {n} command"} for n in inj],
                "isSynced": True,
            }),
            lay.time_plot("Energizing time [us] / rail pressure [bar]",
                          [(f"/injector/{n}/shot.energizing_time_us", f"ET injector {n}") for n in inj]
                          + [("/injector/1/shot.rail_pressure_bar", "rail pressure")]),
            lay.panel("RawMessages", {"foxglovePanelTitle": "Device status",
                                      "topicPath": "/device/status", "diffEnabled": False,
                                      "diffMethod": "custom", "diffTopicPath": "",
                                      "showFullMessageForDiff": False, "expansion": "all"}),
            lay.panel("RawMessages", {"foxglovePanelTitle": "Last command (rejections carry the reason)",
                                      "topicPath": "/injector/1/command", "diffEnabled": False,
                                      "diffMethod": "custom", "diffTopicPath": "",
                                      "showFullMessageForDiff": False, "expansion": "all"}),
        ]),
        "row", 55,
    )
    tabs = [{"title": "Overview", "layout": overview}]
    for n in inj:
        tabs.append({"title": f"Injector {n}", "layout": split(
            stack([
                lay.trace_plot(n, f"Injector {n}: current [mA] and voltage [mV]",
                               [("current_ma", "current mA"), ("voltage_mv", "voltage mV")]),
                lay.trace_plot(n, f"Injector {n}: armature and needle lift [nm]",
                               [("armature_lift_nm", "armature"), ("needle_lift_nm", "needle")]),
            ]),
            stack([
                lay.trace_plot(n, f"Injector {n}: control chamber pressure [kPa]",
                               [("chamber_pressure_kpa", "chamber kPa")]),
                lay.trace_plot(n, f"Injector {n}: injection rate [mg/s] and quantity [ug]",
                               [("injection_rate_mg_per_s", "rate mg/s"), ("quantity_ug", "quantity ug")]),
            ]),
            "row",
        )})
    root = lay.panel("Tab", {"activeTabIdx": 0, "tabs": tabs})
    return {
        "configById": lay.config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": root,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--injectors", type=int, default=4)
    parser.add_argument("--output", default=str(Path(__file__).with_name("vinjector-layout.json")))
    args = parser.parse_args()
    Path(args.output).write_text(json.dumps(build(args.injectors), indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
