r"""An estimator's compiled step: its state in arrays, for a sample loop that never returns to Python.

An estimator that has one defines ``compiled_step() -> CompiledStep | None``: ``None`` when
its configuration needs the Python :meth:`~mhe_drive.estimators.base.Estimator.step` (an
option the compiled code does not implement). The arrays of a :class:`CompiledStep` are the
estimator's own state (views, updated in place), so after a compiled run the estimator is
where the Python loop would have left it. :meth:`~mhe_drive.estimators.base.Estimator.step`
stays the reference: the compiled code gives the same numbers.

A wrapper that only observes (``RecordingEstimator``) passes its inner estimator's step on
with a hook (:meth:`CompiledStep.with_hook`) that receives the run's per-sample outputs
(:class:`CompiledOutputs`); a wrapper that changes what the estimator sees defines no
``compiled_step`` and the Python loop runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mhe_drive.estimators.base import Measurement

#: the estimators with a compiled step, by the loop kernel that runs them
AF_OBSERVER = "af-observer"
MHE = "mhe"


@dataclass(frozen=True)
class CompiledOutputs:
    """The per-sample outputs of a compiled run of ``n`` samples.

    Attributes
    ----------
    step_time : (n,) float array
        Time of the estimator's compiled step [s].
    info : dict of str -> (n,) float array
        The scalar entries the Python step puts in ``Estimate.info`` (1.0 / 0.0 for a truth
        value, NaN on samples without the entry).
    """

    step_time: np.ndarray
    info: dict[str, np.ndarray]


@dataclass(frozen=True)
class CompiledStep:
    """What a compiled sample loop needs of an estimator.

    Attributes
    ----------
    kind : str
        Which compiled step (:data:`AF_OBSERVER`, :data:`MHE`).
    arrays : tuple
        The estimator's state and parameters in the order its kernel takes them: numpy
        arrays, or named tuples of arrays and scalars.
    flags : tuple
        Its scalar switches (bools, ints, floats).
    check_first : callable or None
        Called with the first sample's :class:`~mhe_drive.estimators.base.Measurement`
        (phase currents: NaN where not sensed, 0 elsewhere) before the run; raises what the
        Python step would raise on it.
    hooks : tuple of callables
        Called in turn with the :class:`CompiledOutputs` after the run.
    """

    kind: str
    arrays: tuple[Any, ...]
    flags: tuple[Any, ...] = ()
    check_first: Callable[[Measurement], None] | None = None
    hooks: tuple[Callable[[CompiledOutputs], None], ...] = field(default_factory=tuple)

    def with_hook(self, hook: Callable[[CompiledOutputs], None]) -> CompiledStep:
        """This step with ``hook`` added to its hooks."""
        return replace(self, hooks=(*self.hooks, hook))

    def finish(self, outputs: CompiledOutputs) -> None:
        """Run the hooks on the run's outputs."""
        for hook in self.hooks:
            hook(outputs)


def compiled_step(estimator: object) -> CompiledStep | None:
    """``estimator.compiled_step()`` when it defines one, else ``None``."""
    method = getattr(estimator, "compiled_step", None)
    if not callable(method):
        return None
    step = method()
    return step if isinstance(step, CompiledStep) else None
