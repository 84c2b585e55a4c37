"""The dataset runner: articap.toml (dataset), each sequence's manifest of what ran on what (manifest),
one sequence's stages with their caching (sequence), and many sequences on processes or Dask (batch).
It decides what is stale, calls the operations and writes their results; it holds no verb's rules.
"""
