"""Planner benchmarks (run through `uavscan bench NAME`)."""
