"""Paper 001's drive and its Table II."""

from __future__ import annotations

#: the drive parameter set of paper 001
DRIVE = "andersson2018"

#: 001 Table II: N -> (mean RMS angle error [deg], standard deviation [deg], turnaround [us]);
#: N = 0 is the active-flux observer
PAPER_TABLE_II = {
    1: (4.77, 0.177, 8.8),
    2: (3.67, 0.123, 20.8),
    3: (3.33, 0.120, 38.1),
    4: (3.23, 0.094, 61.3),
    5: (3.19, 0.088, 93.4),
    0: (3.91, 0.135, 0.4),
}
