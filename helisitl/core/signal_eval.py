"""The compiled evaluation of signal rows (:mod:`helisitl.core.signals`), for the hot path."""

import math

from .jit import njit


@njit
def evaluate(row, t):
    """Value of the signal row at time t (compiled; the hot path evaluates bounds with it)."""
    value = row[0]
    for i in range(int(row[1])):
        value += row[2 + 3 * i] * math.sin(row[3 + 3 * i] * t + row[4 + 3 * i])
    return value


@njit
def evaluate_references(table, t, refs):
    """Every row of a signal table at time ``t`` into ``refs`` (the controller's reference vector)."""
    for i in range(table.shape[0]):
        refs[i] = evaluate(table[i], t)
