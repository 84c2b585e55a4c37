"""Stages, artifact store, dataset config, the CLI and batch executors: the only code that touches files."""
