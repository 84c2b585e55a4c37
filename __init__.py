"""articap: capture-side processing for hand-object datasets (ARCTIC, GRAB).

Floors, each importing only those below it (import-linter holds them in `make test`):

    articap.pipelines   the file edge: CLI verbs, project files, demos
    articap.sim         simulated objects, hands and captures with exact ground truth
    articap.calib       rotation-axis calibration of articulated objects
    articap.solvers     per-frame maths: rigid pose, articulation, LBS models, marker fitting, evaluation
    articap.capture     marker data (MarkerStream, layouts, cleaning) and capture file formats
    articap.geometry, articap.errors   the ground floor: shared geometry and the error family
"""
__version__ = "0.1.0"
