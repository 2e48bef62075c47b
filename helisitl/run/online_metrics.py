"""Alias: the old path of the metrics gathered inside the compiled loop; the module lives in
:mod:`helisitl.analysis.online_metrics` now. Its names stay importable from here for user code; the product
imports :mod:`helisitl.analysis.online_metrics`."""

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
