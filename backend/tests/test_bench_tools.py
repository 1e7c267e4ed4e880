"""The measurement tools' own arithmetic (physmotion.bench.tools)."""

import numpy as np

from physmotion.bench.tools import vel_parts


def test_vel_parts_splits_a_drift_from_a_wobble_and_by_axis():
    parts = vel_parts.parts
    fps, T = 30.0, 40
    rng = np.random.default_rng(0)
    gt = np.cumsum(rng.normal(0, 0.01, (T, 3, 3)), axis=0)
    assert parts(gt + 0.05, gt, fps, 9)["all"] < 1e-9  # a constant offset has no velocity error
    drift = gt.copy()
    drift[..., 0] += np.linspace(0, 0.3, T)[:, None]  # 0.3 m along camera x over the clip: 0.23 m/s
    d = parts(drift, gt, fps, 9)
    assert abs(d["all"] - 0.3 / (T - 1) * fps) < 1e-6 and abs(d["x"] - d["all"]) < 1e-6 and d["y"] < 1e-9
    assert d["slow"] > 0.99 * d["all"] and d["fast"] < 0.01 * d["all"]
    wobble = gt.copy()
    wobble[..., 2] += 0.01 * (-1.0) ** np.arange(T)[:, None]  # 1 cm back and forth in depth every frame
    w = parts(wobble, gt, fps, 9)
    assert abs(w["z"] - 0.6) < 1e-6 and w["fast"] > 5 * w["slow"]  # the fit's ends leak a little
