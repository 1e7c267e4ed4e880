"""physmotion: physically plausible 3d human motion from monocular video.

One reconstruction, stage by stage (each a module named after it):
schema (files in/out) -> kinematic (camera, shape, pose, ground) -> body (capsules, masses)
-> sim (the only pybullet code) -> losses (pure terms) -> optimize (CMA-ES over windows,
executor) -> result (tracks, contacts, metrics). `reconstruct.py` strings them together.
"""

__version__ = "0.1.0"
