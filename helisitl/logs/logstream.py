"""Alias: the message-by-message reader's old path; the reader lives in :mod:`helisitl.logs.logread` now (the one
reader of the logs, whole channels and message by message alike). Kept so that scripts importing these names
from here keep working; the product imports :mod:`helisitl.logs.logread`."""

from .logread import LogReader, count_messages, read_messages

read_log = read_messages  # the name callers use (``from helisitl.logs.recorder import read_log``)

__all__ = ["LogReader", "count_messages", "read_log", "read_messages"]
