"""Paper 001 (Andersson & Thiringer 2018): the active-flux MHE against the active-flux
observer. Reference values: :mod:`.reference`; case kinds: :mod:`.cases`; Table II and the
figures: :mod:`.figures`."""

from mhe_drive.papers.p001.cases import CASE_KINDS

__all__ = ["CASE_KINDS"]
