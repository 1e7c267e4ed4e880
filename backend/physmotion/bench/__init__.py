"""The benchmarks: synthetic clips from motion capture, the real-video suite, the error budget, metrics."""
