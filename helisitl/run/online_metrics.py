"""The metrics gathered inside the compiled loop, now :mod:`helisitl.analysis.online_metrics`; its names
stay importable from here for code that imports ``helisitl.run.online_metrics``."""

from helisitl.analysis.online_metrics import (  # noqa: F401 - re-exported
    ACC_SIZE,
    AXIS_KEYS,
    SCRATCH_WIDTH,
    TOP_KEYS,
    contract,
    finish,
    new_accumulator,
    record,
)
