"""The embedded default: the simulated dataset as files with its truth (dataset, truth) and the demo that
runs the batch on it and scores it (run).
"""
