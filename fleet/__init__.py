"""The library every process links, importing no other package of the project: errors,
`geometry` (the one copy of each formula), `scenario` (schema, loading, resolution,
generator), `faults` (schema, filter), `wire` (messages, keys), `net` (sessions, nodes,
mailbox) and `runtime` (the process runtime and its command line)."""
