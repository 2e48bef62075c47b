"""A run log message by message: the names scripts import from here, now served by :mod:`helisitl.logs.logread`
(the one reader of the logs, whole channels and message by message alike)."""

from .logread import LogReader, count_messages, read_messages

read_log = read_messages  # the name callers use (``from helisitl.logs.recorder import read_log``)

__all__ = ["LogReader", "count_messages", "read_log", "read_messages"]
