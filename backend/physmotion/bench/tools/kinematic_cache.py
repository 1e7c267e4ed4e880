"""Kinematic stage kept on disk between runs of the engine scripts (mini, open_loop):
a pickled `Reconstruction`, keyed by the detections, the ground file and the kinematic settings
(all of them, defaults included: a changed default must not hand back a stale track)."""

import hashlib
import json
import pickle
from dataclasses import asdict
from pathlib import Path

from physmotion.kinematic.fit import KinematicConfig
from physmotion.reconstruct import Reconstruction


def reconstruction(det: dict, ground: dict | None, kinematic: dict, cache: str | None) -> Reconstruction:
    """The Reconstruction of det (fitted now, or loaded from `cache` when it was fitted before)."""
    kin = KinematicConfig(**kinematic)
    if not cache:
        return Reconstruction(det, ground=ground, kinematic=kin)
    # det["source"] only describes where the detections came from (the synthetic noise settings, say);
    # the fit never reads it, so it is not part of the key.
    fitted = {k: v for k, v in det.items() if k != "source"}
    key = hashlib.sha1(json.dumps([fitted, ground, asdict(kin)], sort_keys=True, default=str).encode()).hexdigest()[:16]
    path = Path(cache) / f"{key}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    rec = Reconstruction(det, ground=ground, kinematic=kin)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(rec))
    return rec


def set_body(rec: Reconstruction, fields: dict) -> None:
    """Set Body fields (e.g. inertia_floor_kgm2) on a reconstruction's body, for experiments."""
    for k, v in fields.items():
        if not hasattr(rec.body, k):
            raise SystemExit(f"--body: Body has no field {k!r}")
        setattr(rec.body, k, v)
