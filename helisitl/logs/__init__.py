"""Run logs (MCAP): recorder (bus -> MCAP), logwrite (in-process run -> the same MCAP), logread,
logseries (per-step series), loginfo, logplot, logreport, logexport, and the ``heli-log`` CLI."""
