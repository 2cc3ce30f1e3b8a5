"""Orchestration: launching a fleet (embedded router, children, supervision, restarts,
progress), injecting faults into a live run, and the compare / sweep / suite commands."""
