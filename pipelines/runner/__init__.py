"""The dataset runner: articap.toml (dataset), what runs once per object and subject (prepare), each
sequence's stages and what they read (stages), running a sequence with its cache, lock and warnings
(sequence, with manifest), and many sequences on processes or Dask (batch). It decides what is stale, calls
the operations and writes their results; it holds no verb's rules.
"""
