"""Deprecated alias of :mod:`helisitl.testing.hostile` (``from helisitl.run import hostile`` keeps working).
It belongs to the testing layer (tests/test_layering.py): nothing in the run imports it."""

from helisitl.testing.hostile import *  # noqa: F403
