"""Alias: the hostile frames' old path; the module lives in :mod:`helisitl.testing.hostile` now.

It re-exports that module's names so that ``from helisitl.run import hostile`` keeps working in user code.
It belongs to the testing layer (tests/test_layering.py): nothing in the product imports it."""

from helisitl.testing.hostile import *  # noqa: F403
