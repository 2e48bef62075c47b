"""Scoring a run: metrics (the metrics contract, computed from per-step series) and online_metrics (the
same numbers gathered frame by frame inside the compiled in-process loop). Below the logs and the run,
which both score runs; plain numpy, no I/O."""
