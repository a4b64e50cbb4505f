"""slacbench evaluation: metrics, the Cramér-Rao bound, the CLI, sweeps and reports."""
