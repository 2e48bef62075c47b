"""The wire form of what both sides exchange, encoded and decoded in one place.

Signals (:mod:`helisitl.core.signals`) travel in HELI_TRAJECTORY / HELI_BOUNDARY as
``c, n_terms, a[3], w[3], p[3]`` (doubles, so a signal reaches the controller bit for bit).
"""

from __future__ import annotations

import numpy as np

from helisitl.core.signals import MAX_TERMS, SIGNAL_WIDTH


def row_from_fields(c, n_terms, a, w, p) -> np.ndarray:
    row = np.zeros(SIGNAL_WIDTH)
    row[0], row[1] = c, n_terms
    for i in range(min(int(n_terms), MAX_TERMS)):
        row[2 + 3 * i : 5 + 3 * i] = (a[i], w[i], p[i])
    return row


def fields_from_row(row) -> tuple:
    n = int(row[1])
    a, w, p = [0.0] * 3, [0.0] * 3, [0.0] * 3
    for i in range(n):
        a[i], w[i], p[i] = row[2 + 3 * i : 5 + 3 * i]
    return float(row[0]), n, a, w, p
