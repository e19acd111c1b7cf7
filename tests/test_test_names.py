"""The test modules' base names are unique: pytest imports them by base name (no packages
under tests/), so two of one name stop the whole run at collection, which a run of one
directory does not show."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

TESTS = Path(__file__).parent


def test_test_module_names_are_unique():
    where = defaultdict(list)
    for path in TESTS.rglob("test_*.py"):
        where[path.name].append(str(path.relative_to(TESTS)))
    twice = {name: paths for name, paths in where.items() if len(paths) > 1}
    assert not twice, f"test modules sharing a base name: {twice}"
