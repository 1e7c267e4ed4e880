"""physmotion: physically plausible 3d human motion from monocular video.

One reconstruction, stage by stage (each a module named after it):
schema (files in/out) -> kinematic (camera, shape, pose, ground) -> body (capsules, masses)
-> sim (the only pybullet code) -> losses (pure terms) -> optimize (CMA-ES over windows,
executor) -> result (tracks, contacts, metrics). `reconstruct.py` strings them together.
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__ = _version("physmotion")  # the one source: [project] version in backend/pyproject.toml
except PackageNotFoundError:  # a source tree that was never installed (scripts/setup installs it)
    __version__ = "0+unknown"
