"""The fault kinds, one module each (docs/FAULTS.md, "Adding a kind"). A module here that
defines `KIND` (its FaultSpec subclass) is a kind: fleet.faults.registry finds it, in the
order of the module names; nothing else needs to list it."""
