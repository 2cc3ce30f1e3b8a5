"""Analysis of runs: the ground-truth safety monitor, the report (json, md, figures),
rebuilding a report from a recording, inspecting recordings, checking scenarios.
Imports the library (`fleet`) and the recording reader (`recorder.mcap_io`), never
`orchestration`."""
