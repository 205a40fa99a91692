"""The one goodness-of-fit measure of the package: NRMSE fit, as MATLAB's ``compare``."""
from __future__ import annotations

import numpy as np

__all__ = ['nrmse_fit']


def nrmse_fit(measured: np.ndarray, predicted: np.ndarray) -> float:
    """NRMSE fit (%): ``100 (1 - |y - yhat| / |y - mean(y)|)`` over the compared samples.

    100 is a perfect fit, 0 no better than the mean, negative worse than the mean.

    NaN rule: a sample where the measurement is not finite or the prediction is NaN is left
    out (a hole in the recording's grid, or of a replay); an infinite prediction is kept, so
    a diverged replay fits -inf. NaN when fewer than 2 samples remain or the measurement is
    constant over them.
    """
    y = np.asarray(measured, dtype=float)
    yhat = np.asarray(predicted, dtype=float)
    ok = np.isfinite(y) & ~np.isnan(yhat)
    if not ok.all():
        if np.count_nonzero(ok) < 2:
            return float('nan')
        y, yhat = y[ok], yhat[ok]
    spread = float(np.linalg.norm(y - y.mean()))
    if spread == 0.0:
        return float('nan')
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / spread))
