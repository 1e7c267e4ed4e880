"""Physics: contacts with the ground and boxes, scene parameters change the outcome, determinism."""

import numpy as np
import pytest

from physmotion.body.model import build_body
from physmotion.physics.sim import Sim, resolve_scene


@pytest.fixture(scope="module")
def body():
    return build_body(height_m=1.75)


def _hold_rest(sim, steps):
    tq = np.tile([0, 0, 0, 1.0], (sim.n_skeleton_joints, 1))
    return sim.rollout(np.tile(tq, (steps, 1, 1)), 1, 0.5)


def test_body_lands_on_ground_and_stays_above_it(body):
    sim = Sim(body, dt_s=0.01)
    sim.set_state(sim.rest_state(height=1.2))
    pos, _, _ = _hold_rest(sim, 100)
    cs = sim.contacts()
    assert cs and all(c["other"] == "ground" for c in cs)
    assert sum(c["normal_force"] for c in cs) > 0.5 * body.mass_kg * 9.81  # carries its weight
    assert {c["body"] for c in cs} & {"l_foot", "r_foot", "l_toes", "r_toes"}
    assert all(c["point"][1] > -0.02 for c in cs)
    sim.close()


def test_contact_with_a_box(body):
    scene = {"obstacles": [{"type": "box", "center_m": [0, 0.25, 0], "half_extents_m": [0.5, 0.25, 0.5]}]}
    sim = Sim(body, scene, dt_s=0.01)
    sim.set_state(sim.rest_state(height=1.7))
    pos, _, _ = _hold_rest(sim, 80)
    cs = sim.contacts()
    assert any(c["other"] == "obstacle0" for c in cs)
    assert pos[-1][1] > 0.5 + 0.8  # standing on the box, not on the floor
    sim.close()


def _slide(body, friction):
    scene = {"ground": {"tilt_deg": [20, 0], "lateral_friction": friction}}
    sim = Sim(body, scene, dt_s=0.01)
    st = sim.rest_state(height=1.5)
    st.base_pos[2] = 0.0
    sim.set_state(st)
    pos, _, _ = _hold_rest(sim, 120)
    sim.close()
    return pos


def test_friction_changes_the_outcome_of_the_same_controls(body):
    slippery, grippy = _slide(body, 0.05), _slide(body, 1.5)
    d_slip = np.linalg.norm(slippery[-1][[0, 2]] - slippery[0][[0, 2]])
    d_grip = np.linalg.norm(grippy[-1][[0, 2]] - grippy[0][[0, 2]])
    assert d_slip > d_grip + 0.2


def _sink(body, ground):
    sim = Sim(body, {"ground": ground}, dt_s=0.01)
    sim.set_state(sim.rest_state())
    pos, _, _ = _hold_rest(sim, 100)
    sim.close()
    return pos[:, 1].min()


def test_soft_ground_lets_the_body_sink(body):
    hard = _sink(body, {})
    soft = _sink(body, {"contact_stiffness": 3000.0, "contact_damping": 300.0})
    assert soft < hard - 0.02


def test_same_controls_same_rollout_after_restore(body):
    sim = Sim(body, dt_s=0.01)
    sim.set_state(sim.rest_state())
    sid = sim.save()
    rng = np.random.default_rng(1)
    tq = np.tile([0, 0, 0, 1.0], (60, sim.n_skeleton_joints, 1))
    tq[:, :, :3] += rng.normal(0, 0.05, tq[:, :, :3].shape)
    tq /= np.linalg.norm(tq, axis=-1, keepdims=True)
    sim.rollout(tq, 3, 0.5)
    sim.rollout(tq[::-1].copy(), 3, 0.5)  # something else in between
    sim.restore(sid)
    b = sim.rollout(tq, 3, 0.5)
    sim.restore(sid)
    c = sim.rollout(tq, 3, 0.5)
    assert np.array_equal(b[0], c[0]) and np.array_equal(b[2], c[2])
    # a second world with another history gives the same rollout from the same state
    other = Sim(body, dt_s=0.01)
    other.set_state(other.rest_state(height=2.0))
    _hold_rest(other, 30)
    other.set_state(sim.rest_state())
    oid = other.save()
    other.restore(oid)
    d = other.rollout(tq, 3, 0.5)
    assert np.allclose(d[0], c[0], atol=1e-9)
    sim.close()
    other.close()


def test_scene_defaults_are_a_hard_floor():
    s = resolve_scene(None)
    assert s["ground"]["lateral_friction"] == 0.9 and s["ground"]["contact_stiffness"] is None
    assert s["obstacles"] == [] and s["gravity_mps2"] == pytest.approx(9.81)


def _hold_crouch_error(floor: float) -> np.ndarray:
    """Mean tracking error (deg) of each joint over the second half second of holding a slight
    crouch (knees 0.3 rad, head nodding) on the floor: the ankles carry the body, the neck the head."""
    from physmotion.body.rotation import quat_angle, rotvec_to_quat

    b = build_body(height_m=1.75)
    b.inertia_floor_kgm2 = floor
    sim = Sim(b, dt_s=1 / 90)
    sim.set_state(sim.rest_state())
    names = b.skeleton.joint_names
    rv = np.zeros((sim.n_skeleton_joints, 3))
    for n, v in (
        ("l_knee", 0.3),
        ("r_knee", 0.3),
        ("l_hip", -0.15),
        ("r_hip", -0.15),
        ("l_ankle", -0.15),
        ("r_ankle", -0.15),
        ("neck", 0.3),
    ):
        rv[names.index(n), 0] = v
    tq = rotvec_to_quat(rv)
    _, _, jq = sim.rollout(np.tile(tq, (90, 1, 1)), 1, 6.0)
    sim.close()
    return np.degrees(2 * quat_angle(jq[-45:], tq[None])).mean(0)


def test_inertia_floor_lets_the_solver_hold_light_links():
    """Without the floor, Bullet's solver leaves the loaded ankles and the neck (light links between
    heavy ones) degrees off their targets; with it they hold (Body.inertia_floor_kgm2)."""
    names = build_body().skeleton.joint_names
    light = [names.index(n) for n in ("l_ankle", "r_ankle", "neck")]
    off, on = _hold_crouch_error(0.0)[light], _hold_crouch_error(0.01)[light]
    assert off.mean() > 1.0
    assert on.mean() < 0.6 * off.mean()


def test_add_base_velocity_moves_the_whole_body_with_it(body):
    """The searched start velocity: added to the root, every link takes it (no gravity, no ground in reach)."""
    sim = Sim(body, {"gravity_mps2": 0.0}, dt_s=0.01)
    sim.set_state(sim.rest_state(height=3.0))
    before = sim.get_state()
    sim.add_base_velocity(np.array([0.5, 0.0, -0.2]), np.zeros(3))
    after = sim.get_state()
    assert np.allclose(after.base_lin_vel - before.base_lin_vel, [0.5, 0.0, -0.2], atol=1e-9)
    assert np.allclose(after.joint_vel, before.joint_vel)
    pos, _, _ = _hold_rest(sim, 20)
    assert np.allclose(pos[-1] - before.base_pos, [0.1, 0.0, -0.04], atol=2e-3)  # 20 steps of 0.01 s
    sim.close()


def _assist(sim, steps, bound_bw, offset=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)):
    """A root-assist reference from the rest pose's pelvis where it starts (+ offset), moving at `vel` m/s, bound
    in body weights (the lists Sim.assist_step reads)."""
    import pybullet as pb

    com, quat = pb.getBasePositionAndOrientation(sim.uid, physicsClientId=sim.cid)
    weight = sim.body.link_mass_kg.sum() * 9.81
    t = (np.arange(steps) + 1) * sim.dt_s
    return {
        "com": (np.add(com, offset) + np.outer(t, vel)).tolist(),
        "vel": np.tile(vel, (steps, 1)).tolist(),
        "quat": np.tile(quat, (steps, 1)).tolist(),
        "omega": np.zeros((steps, 3)).tolist(),
        "rate": 2 * np.pi * 3.0,
        "max_force": bound_bw * weight,
        "weight_n": weight,
    }


def test_the_root_assist_holds_the_pelvis_within_its_bound_and_reports_its_force(body):
    """No ground: an assist bounded above the body's weight holds the pelvis where its reference is (and moves it
    10 cm sideways with it), reporting about a body weight; one bounded at half a body weight cannot, reports its
    bound, and the body falls, slower than freely. Switched off, the world simulates as one that never had it."""
    steps, tq = 120, np.tile([0, 0, 0, 1.0], (120, body.skeleton.n_joints, 1))
    out = {}
    for bound in (1.5, 0.5, 0.0):
        sim = Sim(body, {"ground": {"height_m": -50.0}}, dt_s=0.01)
        sim.set_state(sim.rest_state())
        start = sim.read_pose()[0]
        a = _assist(sim, steps, bound, (0.1, 0.0, 0.0)) if bound else None
        pos, _, _ = sim.rollout(tq, 1, 0.5, a, measure=True)
        out[bound] = (pos[-1] - start, sim.assist_force_n / (body.link_mass_kg.sum() * 9.81))
        sim.close()
    (held, f_held), (sagged, f_sag), (free, _) = out[1.5], out[0.5], out[0.0]
    assert abs(held[0] - 0.1) < 0.01 and abs(held[1]) < 0.02
    assert 0.9 < f_held[-10:].mean() < 1.1  # it carries the body's weight
    assert np.allclose(f_sag[-10:], 0.5, atol=0.01)  # at its bound
    assert free[1] < sagged[1] < -0.5 * 9.81 * 1.2**2 * 0.3  # falls, slower than freely
    # after an assisted rollout, an unassisted one is the same as in a world that never had the assist
    sim, other = Sim(body, dt_s=0.01), Sim(body, dt_s=0.01)
    for s in (sim, other):
        s.set_state(s.rest_state())
    sid = sim.save()
    sim.rollout(tq, 1, 0.5, _assist(sim, steps, 1.0))
    sim.restore(sid)
    a, b = sim.rollout(tq, 1, 0.5), other.rollout(tq, 1, 0.5)
    assert np.allclose(a[0], b[0], atol=1e-9) and np.allclose(a[2], b[2], atol=1e-9)
    sim.close()
    other.close()


def test_the_root_assist_follows_a_moving_reference_at_its_speed(body):
    """No gravity, no ground: a reference moving at 0.5 m/s. The assist gives the pelvis that velocity (it asks for
    the reference's velocity, not just its place) and keeps it within a centimetre of it."""
    sim = Sim(body, {"ground": {"height_m": -50.0}, "gravity_mps2": 0.0}, dt_s=0.01)
    sim.set_state(sim.rest_state())
    steps = 100
    a = _assist(sim, steps, 1.0, vel=(0.5, 0.0, 0.0))
    pos, _, _ = sim.rollout(np.tile([0, 0, 0, 1.0], (steps, body.skeleton.n_joints, 1)), 1, 0.5, a)
    import pybullet as pb

    com, _ = pb.getBasePositionAndOrientation(sim.uid, physicsClientId=sim.cid)
    v, _ = pb.getBaseVelocity(sim.uid, physicsClientId=sim.cid)
    assert abs(v[0] - 0.5) < 0.02
    assert np.linalg.norm(np.subtract(com, a["com"][-1])) < 0.01
    sim.close()
