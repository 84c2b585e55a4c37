"""Simulated datasets with exact ground truth: procedural articulated objects (`objects`), object
captures and the embedded default dataset (`captures`), hand motions and hand captures (`hands`)."""
