"""The orchestrator, by role: fmi (FMU import), hosting (where agents run), runtime (one run), analysis
(after and across runs), common (shared helpers) and cli (the verb table); docs/architecture.md."""
