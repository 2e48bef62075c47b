"""Orchestration: commands that fly many runs (montecarlo) and what they share."""
