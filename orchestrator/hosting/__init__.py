"""Where the agents run: in the orchestrator's process, or as processes over Eclipse Zenoh."""
