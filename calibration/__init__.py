"""Camera-to-robot calibration (ChArUco hand-eye and the paper's depth-based method): see docs/BENCHMARKS.md."""
