"""One module per CLI verb. Each defines HELP (one line), add_arguments(parser) and run(args) -> int.

Top-level imports stay light (the CLI imports every command to build its parser); heavy imports go in run().
"""
