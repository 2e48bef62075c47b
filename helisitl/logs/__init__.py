"""Run logs (MCAP): recorder (bus -> MCAP, live: sink writes, loss counts what never came), channels (the
file's layout and its JSON-twin rule), run_metadata, logwrite (in-process run -> the same MCAP), logcopy
(recover, rewrite the JSON twins), logread (the one reader: whole channels as arrays, or message by
message, on mcapfile's record walker; logstream keeps the message reader's former names), logseries
(per-step series), loginfo, logplot, logreport, logexport, and the ``heli-log`` CLI."""
