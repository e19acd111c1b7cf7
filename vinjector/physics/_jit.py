"""How the model's functions are compiled (one place for the options).

- ``cache=True``: compiled once per machine, so a second process starts in about a second.
- ``error_model="numpy"``: a float division by zero gives inf/nan rather than raising.
  numba's default puts a check before every division, which keeps LLVM from inlining the
  small block functions: the right-hand side ran six times slower with it. Validation keeps
  every parameter the model divides by away from zero.
- no ``fastmath``: results stay bit for bit the same, so replays can be verified.
"""

from numba import njit


def jit(function=None, *, nogil: bool = False):
    decorate = njit(cache=True, error_model="numpy", nogil=nogil)
    return decorate if function is None else decorate(function)
