"""The kinematic stage: camera, shape, pose, ground plane."""
