"""The metrics contract, now :mod:`helisitl.analysis.metrics` (below the logs and the run, which both
score runs); its names stay importable from here for code that imports ``helisitl.run.metrics``."""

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
