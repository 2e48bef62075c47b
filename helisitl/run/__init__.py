"""Orchestration: commands that fly scenarios and compare runs (GUIDE.md target tree)."""
