"""slacbench datasets: the recording type, the simulator, scenarios and real-data loaders."""
