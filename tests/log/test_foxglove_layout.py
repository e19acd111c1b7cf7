"""foxglove/vinjector-layout.json matches the topics and fields of a real device log."""

from __future__ import annotations

import json
import re
from pathlib import Path

from vinjector.log.reader import LogFile

LAYOUT = Path(__file__).parents[2] / "foxglove" / "vinjector-layout.json"


def _panel_ids(tree) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    return _panel_ids(tree["first"]) + _panel_ids(tree["second"])


def _paths(config: dict) -> list[str]:
    out = [p["value"] for p in config.get("paths", [])]
    if "xAxisPath" in config:
        out.append(config["xAxisPath"]["value"])
    if "topicPath" in config:
        out.append(config["topicPath"])
    return out


def test_layout_structure_and_paths(device_log):
    layout = json.loads(LAYOUT.read_text())
    configs = layout["configById"]
    root = _panel_ids(layout["layout"])
    assert len(root) == 1 and root[0].startswith("Tab!")
    used = []
    for tab in configs[root[0]]["tabs"]:
        used += _panel_ids(tab["layout"])
    assert set(used) | set(root) == set(configs), "every panel placed exactly once"
    assert len(used) == len(set(used))

    log = LogFile(device_log)
    first = {}
    for m in log.messages():
        first.setdefault(m.topic, m.data)
    checked = 0
    for pid, config in configs.items():
        for path in _paths(config):
            match = re.fullmatch(r"(/[\w/]+?)(?:\.(\w+)(\[:\])?)?", path)
            assert match, path
            topic, field, _ = match.groups()
            assert topic in first, f"{pid}: topic {topic} not in a device log"
            if field is not None:
                assert field in first[topic], f"{pid}: {topic} has no field {field}"
            checked += 1
    assert checked > 40
