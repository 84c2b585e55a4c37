"""The file edge: the `articap` CLI (one module per verb in `commands`), reading and writing the project's
own files, and the demos that run the whole chain on the simulated dataset."""
