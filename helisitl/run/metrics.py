"""Alias: the metrics contract's old path; the module lives in :mod:`helisitl.analysis.metrics` now (below the
logs and the run, which both score runs). Its names stay importable from here for user code; the product
imports :mod:`helisitl.analysis.metrics`."""

from helisitl.analysis.metrics import (  # noqa: F401 - re-exported
    AXES,
    DEG,
    OSC_FMIN_HZ,
    STARTUP_S,
    compute,
    convergence_time,
    dominant_oscillation,
    spectrum,
    summary,
    table,
)
