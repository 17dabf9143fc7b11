"""Paper 002 (Preindl 2020): direct position and speed estimation with selective and output
filters. Reference values: :mod:`.reference`; case kinds: :mod:`.cases` (measures in
:mod:`.measures`); figures: :mod:`.figures`."""

from mhe_drive.papers.p002.cases import CASE_KINDS

__all__ = ["CASE_KINDS"]
