"""Run logs (MCAP): recorder (bus -> MCAP, live: sink writes, loss counts what never came), channels (the
file's layout and its JSON-twin rule), run_metadata, logwrite (in-process run -> the same MCAP), logcopy
(recover, rewrite the JSON twins), logread (whole channels as arrays), logstream (message by message),
logseries (per-step series), loginfo, logplot, logreport, logexport, and the ``heli-log`` CLI."""
