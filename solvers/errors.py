"""Exceptions of the solver layer.

Bad input is an exception; a solver that fails to converge is not: it returns a
:class:`~solvers.solution.QPSolution` whose ``status`` says what happened.
Every error subclasses a built-in type so callers can catch ``ValueError`` or
``ImportError`` without knowing this package.
"""


class SolversError(Exception):
    """Base class of every error raised by :mod:`solvers`."""


class InvalidProblemError(SolversError, ValueError):
    """The QP data are malformed: shapes, NaN, ``l > u``, non-symmetric ``P``, changed sparsity."""


class UnknownSolverError(SolversError, ValueError):
    """No backend of that name exists (the message lists the known names)."""


class SolverUnavailableError(SolversError, ImportError):
    """The backend exists but its package is not installed (the message says how to install it)."""


class InvalidSettingsError(SolversError, ValueError):
    """A setting has a bad value, or a backend option is unknown to that backend."""


class SolverUsageError(SolversError, RuntimeError):
    """A persistent solver was used out of order, e.g. ``solve()`` before ``setup()``."""
