"""Solvers for the hybrid injector model: one contract (``base.py``), two implementations."""

from vinjector.physics.solvers.base import SOLVERS, SolverOutput, get_solver

__all__ = ["SOLVERS", "SolverOutput", "get_solver"]
