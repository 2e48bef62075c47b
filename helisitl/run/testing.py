"""Alias: the test harness's old path. The modules live in :mod:`helisitl.testing` now (``harness``, ``flight``,
``clients``, ``options``); this one re-exports their names so that ``from helisitl.run.testing import HeliRun``
keeps working in user code. It belongs to the testing layer (tests/test_layering.py): nothing in the product
imports it."""

from helisitl.protocol.constants import EXIT_LOST  # noqa: F401
from helisitl.testing.clients import free_udp_port, interrupt, wait_udp_flying  # noqa: F401
from helisitl.testing.flight import STATE_COLUMNS as _STATE_COLUMNS  # noqa: F401
from helisitl.testing.flight import Flight  # noqa: F401
from helisitl.testing.harness import HUB_NAME, STOP_TIMEOUT_S, HeliRun, RunFailed, Sitl, TracedVehicle  # noqa: F401
from helisitl.testing.options import (  # noqa: F401
    ALIASES,
    DEG,
    QUANTITIES,
    SIM_FAULTS,
    Options,
    check_sim_fault,
    controller_names,
    controller_overrides,
    fault_args,
    parse_faults,
    quantity,
)
from helisitl.testing.options import bounds_of as _bounds  # noqa: F401
