"""Paper 002's drive and its reported values (section IV-B, D; Fig. 9)."""

from __future__ import annotations

#: the drive parameter set of paper 002
DRIVE = "preindl2020"

#: 002 section IV-B, D: rise time [samples] of the (output filter, estimate) after an injected error
PAPER_RISE_SAMPLES = {
    ("none", "theta"): 1,
    ("none", "omega"): 1,
    ("fir", "theta"): 8,
    ("fir", "omega"): 3,
    ("dual-pll", "theta"): 7,
    ("dual-pll", "omega"): 7,
}

#: 002 Fig. 9: practical bandwidth [kHz] of the speed estimate against the FIR length N
PAPER_FIR_PBW_KHZ = {N: (6.8 if N <= 5 else 4.3 if N <= 8 else 2.3) for N in range(13)}
