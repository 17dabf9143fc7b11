"""Generic figures draw whatever values the metrics take."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from mhe_drive.experiments.figures import metric_figures


def test_metric_figures_draw_infinite_and_equal_values(tmp_path: Path) -> None:
    # 0.1 three times has a mean that rounds above 0.1; a never-settled time is inf.
    rows = {
        "case": ["a", "a", "a", "b", "b", "c"],
        "seed": [0, 1, 2, 0, 1, 0],
        "metric": ["m", "m", "m", "m", "m", "m"],
        "value": [0.1, 0.1, 0.1, 1.0, np.inf, np.inf],
    }
    assert np.mean([0.1, 0.1, 0.1]) > 0.1
    out = metric_figures(pa.table(rows), tmp_path)
    assert out and all(path.exists() and path.stat().st_size > 0 for _, path in out)
