"""Video: decoding with PyAV and the landmark detector."""
