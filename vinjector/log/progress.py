"""A tqdm progress bar over the bytes of a file, only where someone watches."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def byte_progress(total_bytes: int, desc: str, enabled: bool | None = None,
                  min_bytes: int = 4 * 2**20) -> Iterator[Callable[[int], None]]:
    """Yields ``update(position_in_bytes)``. ``enabled=None``: show the bar when stderr is
    a terminal and the file has at least ``min_bytes``."""
    if enabled is None:
        enabled = sys.stderr.isatty() and total_bytes >= min_bytes
    if not enabled:
        yield lambda pos: None
        return
    from tqdm import tqdm

    bar = tqdm(total=total_bytes, desc=desc, unit="B", unit_scale=True, unit_divisor=1024,
               file=sys.stderr, leave=False, mininterval=0.2)
    last = [0]

    def update(pos: int) -> None:
        if pos > last[0]:
            bar.update(pos - last[0])
            last[0] = pos

    try:
        yield update
    finally:
        bar.update(max(0, total_bytes - last[0]))
        bar.close()
