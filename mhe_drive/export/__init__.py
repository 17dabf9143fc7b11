r"""C export of a tuned estimator for a drive controller (``mhe-drive export``).

:func:`export_estimator` builds the estimator exactly as ``estimate`` and the simulator do
(:func:`mhe_drive.estimators.registry.make_estimator`, every default from the nameplate and
the sample period) and writes what its step computes as a self-contained C99 library
(:class:`~mhe_drive.export.library.CLibrary`): one header (the state, input and output
structs, ``init``, ``reset``, ``step``) and one source file, no dynamic memory, no
recursion, nothing beyond ``<math.h>``, every tuned number written with its origin.

:mod:`mhe_drive.export.harness` compiles an exported library with the system C compiler
and runs it sample by sample beside the Python estimator (the tests and
``benchmarks/export.py`` use it).
"""

from mhe_drive.export.library import EXPORTERS, PRECISIONS, CLibrary, ExportContext, export_estimator

__all__ = ["EXPORTERS", "PRECISIONS", "CLibrary", "ExportContext", "export_estimator"]
