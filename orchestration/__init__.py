"""Orchestration: launching a fleet and running it (runner: RunConfig, Run, main; children:
the OS processes; observer: the orchestrator's Zenoh node and what it sees; supervisor:
restarts, kill/freeze faults, deaths, leaders; progress: the status line), injecting faults
into a live run (inject), and the compare / sweep commands."""
