"""An in-process run for tests: the same cores as the processes, float32 wire rounding, no processes, and
the harness's assertions on its arrays (fast: for what does not need the bus)."""

from __future__ import annotations

import numpy as np

from .options import DEG, Options, bounds_of, quantity

# the quantities in the in-process arrays: their column of ``meas``
STATE_COLUMNS = {"X": 0, "Y": 1, "Z": 2, "vx": 3, "vy": 4, "vz": 5, "phi": 6, "theta": 7, "psi": 8}


class Flight:
    """An in-process run of ``options``: ``log`` (inprocess.RunLog), ``series``, ``metrics``, and
    ``hold_within`` on its arrays."""

    def __init__(self, options: Options, duration: float | None = None):
        # imported here: the plugin loads this module in every pytest run, the compiled cores only a flight needs
        from helisitl.analysis import metrics as metrics_mod
        from helisitl.run import inprocess
        from helisitl.run import scenario as scenario_mod

        sc = scenario_mod.load(options.scenario)
        if options.controller not in (None, "proposed"):  # the shipped ones' selectors, or a user's (plugins)
            sc = sc.with_controller(options.controller)
        self.options, self.scenario = options, sc
        self.log = inprocess.run(sc, duration=duration, seed=options.seed)
        self.series = inprocess.series_from_runlog(self.log)
        self.metrics = metrics_mod.compute(self.series)

    def values(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(t, values) of a quantity in the units of the bounds (m, m/s, degrees)."""
        col = STATE_COLUMNS[quantity(name)]
        scale = DEG if col >= 6 else 1.0
        return self.log.t, self.log.meas[:, col].astype(np.float64) * scale

    def hold_within(self, between: tuple[float, float], **bounds) -> None:
        """Fail unless every step with ``between[0] <= t <= between[1]`` is inside ``bounds``."""
        t0, t1 = between
        if self.log.t.size == 0 or self.log.t[-1] < t1 - 2 * self.log.dt:
            raise AssertionError(f"the run ended at t={self.log.t[-1] if self.log.t.size else 0:.2f} s, "
                                 f"before {t1:g} s{' (vehicle lost)' if self.log.lost else ''}")  # fmt: skip
        for name, (lo, hi) in bounds_of(bounds).items():
            t, values = self.values(name)
            inside = (t >= t0) & (t <= t1)
            bad = np.nonzero(inside & ((values < lo) | (values > hi)))[0]
            if bad.size:
                k = bad[0]
                raise AssertionError(f"{name} = {values[k]:.3f} outside [{lo:g}, {hi:g}] at t={t[k]:.3f} s "
                                     f"({bad.size} steps outside between {t0:g} and {t1:g} s)")  # fmt: skip
