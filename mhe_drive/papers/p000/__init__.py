"""Paper 000 (Eull & Preindl): the one-phase-current-sensor virtual-flux observer.
Reference values: :mod:`.reference`; case kinds: :mod:`.cases` (the analysis kind in
:mod:`.identifiability`, the measures of a run in :mod:`.measures`); figures: :mod:`.figures`."""

from mhe_drive.papers.p000.cases import CASE_KINDS

__all__ = ["CASE_KINDS"]
