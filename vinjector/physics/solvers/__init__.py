"""Solvers for the hybrid injector model: one contract (``base.py``), two implementations,
and here the registry that names them (the contract knows no implementation)."""

from vinjector.physics.solvers.base import SolverOutput

SOLVERS = ("fast", "reference")


def get_solver(name: str):
    """The ``solve`` function of solver ``name`` (see ``base.py`` for its contract)."""
    if name == "fast":
        from vinjector.physics.solvers.fast import solve
    elif name == "reference":
        from vinjector.physics.solvers.reference import solve
    else:
        raise ValueError(f"solver {name!r} is not one of {', '.join(SOLVERS)}")
    return solve


__all__ = ["SOLVERS", "SolverOutput", "get_solver"]
