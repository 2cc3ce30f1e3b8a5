"""Shared runtime pieces of formation-fleet: errors, scenario files, wire messages, key
expressions, transport and metrics. The mathematics lives in `agents.cbf` / `agents.control`."""
