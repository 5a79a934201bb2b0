"""After and across runs: run directories, the report, and studies over many runs."""
