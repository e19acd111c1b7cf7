"""How the model's functions are compiled (one place for the options).

- ``cache=True``: compiled once per machine, so a second process starts in about a second.
- ``error_model="numpy"``: a float division by zero gives inf/nan rather than raising.
  numba's default puts a check before every division, which keeps LLVM from inlining the
  small block functions: the right-hand side ran six times slower with it. Validation keeps
  every parameter the model divides by away from zero.
- no ``fastmath``: results stay bit for bit the same, so replays can be verified.
- the cache is dropped whenever a physics source changed (``_drop_stale_cache``).
"""

import hashlib
import os
from pathlib import Path

from numba import njit

_PHYSICS = Path(__file__).resolve().parent
_STAMP = "vinjector-physics-sources.sha256"


def _drop_stale_cache() -> None:
    """Delete the model's compiled cache when any physics source changed since it was made.

    numba keys a cached function on its own file's time stamp only: ``solvers/fast.py``'s
    integrator, compiled with the model's functions inlined, would not notice an edit of
    ``model.py`` (an editable install after ``git pull``) and keep running the old physics.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return          # a cache elsewhere is its owner's to manage
    sources = sorted(_PHYSICS.rglob("*.py"))
    digest = hashlib.sha256()
    for path in sources:
        digest.update(str(path.relative_to(_PHYSICS)).encode() + b"\0" + path.read_bytes())
    value = digest.hexdigest()
    stamp = _PHYSICS / "__pycache__" / _STAMP
    try:
        if stamp.read_text() == value:
            return
    except OSError:
        pass
    try:
        for cache in {path.parent / "__pycache__" for path in sources}:
            for stale in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
                stale.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(value)
    except OSError:
        pass            # a read-only install: numba caches elsewhere and re-stamps itself


_drop_stale_cache()


def jit(function=None, *, nogil: bool = False):
    decorate = njit(cache=True, error_model="numpy", nogil=nogil)
    return decorate if function is None else decorate(function)
