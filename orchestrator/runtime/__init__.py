"""One co-simulation run: the scenario, its events and network, the lock-step master loop, the recorder."""
