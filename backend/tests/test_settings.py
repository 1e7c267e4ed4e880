"""The settings document (shared/schemas/settings.schema.json), OptimizeConfig and the service's routing of
one to the other stay in step: each schema property is a field the engine reads, each exposed field is in
the schema, and the window rule the service checks is the engine's."""

from __future__ import annotations

import dataclasses
import inspect
import math
import re

import jsonschema
import pytest

from physmotion.io.schema import SchemaError, load_shared
from physmotion.kinematic.fit import KinematicConfig
from physmotion.kinematic.focal import fov_deg
from physmotion.physics import losses, optimize
from physmotion.physics.optimize import BUDGETS, CONTROLLERS, OptimizeConfig, config_for_budget, plan_windows
from physmotion.reconstruct import Reconstruction
from physmotion.server import pipeline

SCHEMA = load_shared("schemas/settings.schema.json")
PROPS = SCHEMA["properties"]
FIELDS = {f.name for f in dataclasses.fields(OptimizeConfig)}

# OptimizeConfig fields the service does not expose (the command line's --optimize JSON and the engine's
# scripts set them): a new field goes into the schema or onto this list.
ENGINE_ONLY = {
    "sim_hz",
    "target_smoothing_frames",
    "lead_compensation",
    "balance_kp",
    "balance_kd",
    "motor_gain",
    "opt_dofs",
    "start_velocity_sigma",
    "start_velocity_pivot",
    "tracking",
    "optimizer",
    "lm_step",
}


def test_every_settings_property_is_read_by_the_engine():
    for name in PROPS:
        if name == "budget":
            assert set(PROPS[name]["enum"]) == set(BUDGETS) and PROPS[name]["default"] in BUDGETS
        elif name == "max_gap_s":  # the kinematic stage's: which gaps are bridged
            assert name in pipeline.FRAME_KEYS and name in {f.name for f in dataclasses.fields(KinematicConfig)}
        elif name == "trim":  # the frames to reconstruct
            assert name in pipeline.FRAME_KEYS and name in inspect.signature(Reconstruction).parameters
        elif name == "focal_px":  # the camera: Reconstruction's (and fit_kinematic's) fx
            assert name in pipeline.CAMERA_KEYS and "fx" in inspect.signature(Reconstruction).parameters
        else:
            assert name in FIELDS, f"settings.schema.json has {name!r}, which is no OptimizeConfig field"
    routed = {"budget", "weights", *pipeline.FRAME_KEYS, *pipeline.CAMERA_KEYS}
    assert set(pipeline.SETTINGS_KEYS) == set(PROPS) - routed


def test_every_optimize_config_field_is_in_the_schema_or_engine_only():
    exposed = FIELDS & set(PROPS)
    assert not exposed & ENGINE_ONLY
    missing = sorted(FIELDS - exposed - ENGINE_ONLY)
    assert not missing, f"OptimizeConfig fields neither in settings.schema.json nor engine-only: {missing}"


def test_the_schema_names_the_loss_terms_and_controllers_the_engine_has():
    listed = re.search(r"LossWeights: ([a-z_, ]+)\)", PROPS["weights"]["description"]).group(1)
    assert [t.strip() for t in listed.split(",")] == [f.name for f in dataclasses.fields(losses.LossWeights)]
    assert tuple(PROPS["controller"]["enum"]) == CONTROLLERS


@pytest.mark.parametrize("budget", list(BUDGETS))
def test_every_preset_is_a_valid_settings_document(budget):
    cfg = config_for_budget(budget)
    doc = {k: getattr(cfg, k) for k in pipeline.SETTINGS_KEYS if getattr(cfg, k) is not None}
    jsonschema.validate({"budget": budget, **doc}, SCHEMA)
    assert pipeline.optimize_config({"budget": budget, **doc}) == cfg


def test_every_settings_field_reaches_optimize_config():
    doc = {"window_frames": 10, "overlap_frames": 3, "reanchor_retry": False, "controller": "track", "seed": 7}
    doc["weights"] = {"com": 3.0}
    cfg = pipeline.optimize_config(doc)
    assert all(getattr(cfg, k) == v for k, v in doc.items() if k != "weights") and cfg.weights.com == 3.0


def test_the_service_checks_windows_by_the_engines_rule():
    """check_settings resolves the settings as the engine does (at_fps) and applies check_windows: what it
    accepts plans, what it refuses does not, at any rate."""
    cases = [
        {"window_frames": 8, "overlap_frames": 7},
        {"window_frames": 8, "overlap_frames": 6},
        {"window_frames": 5},  # the overlap in seconds is clamped to the short window
        {"overlap_frames": 15},  # 16 frames at 30 fps: too long an overlap; at 60 fps (32 frames) fine
        {"window_s": 0.2, "overlap_s": 0.3},
    ]
    for fps in (30.0, 60.0):
        for doc in cases:
            try:
                plan_windows(40, pipeline.optimize_config(doc).at_fps(fps))
                plans = True
            except ValueError:
                plans = False
            try:
                pipeline.check_settings(doc, fps)
                accepted = True
            except SchemaError as e:
                accepted = False
                assert e.field in PROPS, e
            assert accepted == plans, (doc, fps)
    with pytest.raises(SchemaError) as err:
        pipeline.check_settings({"window_frames": 8, "overlap_frames": 7})
    assert err.value.field == "overlap_frames" and "smaller than window_frames - 1 = 7" in str(err.value)


def test_the_window_rule_is_written_once():
    """pipeline.py restates no window default: the engine's check is the only one."""
    source = inspect.getsource(pipeline)
    assert "check_windows" in source and not re.search(r"window_frames\", \d", source)
    assert "check_windows(cfg)" in inspect.getsource(optimize.plan_windows)


def test_a_focal_length_must_mean_a_sane_field_of_view():
    """check_focal: null estimates; a positive finite number of pixels whose diagonal field of view on the video
    is 5-170 degrees passes; anything else is refused naming focal_px, with the field of view and the range."""
    size = (1280, 720)
    lo, hi = pipeline.focal_range(size)
    assert fov_deg(lo, *size) == pytest.approx(170.0) and fov_deg(hi, *size) == pytest.approx(5.0)
    assert round(lo) == 64 and round(hi) == 16818
    for ok in (None, math.hypot(*size), lo, hi, 1500):
        pipeline.check_focal(ok, size)
        pipeline.check_settings({"focal_px": ok}, 30.0, size)
    for bad in (0, -5, -0.0, float("nan"), float("inf"), "1500", True, [1500]):
        with pytest.raises(SchemaError) as err:
            pipeline.check_focal(bad, size)
        assert err.value.field == "focal_px" and str(err.value).startswith("focal_px ") and "positive" in str(err.value)
    for bad, fov in ((10, "178.4"), (lo * 0.99, "170.1"), (1e5, "0.8"), (hi * 1.01, "4.95")):
        with pytest.raises(SchemaError) as err:
            pipeline.check_settings({"focal_px": bad}, 30.0, size)
        msg = str(err.value)
        assert err.value.field == "focal_px" and f"{fov}° diagonal field of view" in msg, msg
        assert "1280x720" in msg and "65 to 16818 px" in msg, msg
    pipeline.check_focal(10, None)  # the video's size unknown: only the number is checked
    kinematic = pipeline.kinematic_settings({"focal_px": 900, "trim": [1, 5], "seed": 3})
    assert kinematic == {"focal_px": 900, "trim": [1, 5]}
    assert pipeline.kinematic_settings({"focal_px": None}) == {}
