"""Body: sizes, masses and inertias from the shape; the URDF pybullet loads matches our FK."""

import numpy as np
import pybullet as pb
import pytest

from physmotion.body.model import build_body, capsule_inertia, capsule_volume
from physmotion.body.rotation import quat_to_matrix, rotvec_to_matrix, rotvec_to_quat
from physmotion.physics.sim import Sim


def test_mass_totals_and_default_bmi():
    b = build_body(height_m=1.80)
    assert b.height_m == pytest.approx(1.80)
    assert b.mass_kg == pytest.approx(22 * 1.8**2)
    assert b.link_mass_kg.sum() == pytest.approx(b.mass_kg)
    names = b.skeleton.link_names
    thigh = b.link_mass_kg[names.index("l_thigh")] / b.mass_kg
    assert thigh == pytest.approx(0.1416, rel=1e-3)  # de Leva 1996
    b2 = build_body(height_m=1.80, mass_kg=90)
    assert b2.link_mass_kg.sum() == pytest.approx(90)
    assert np.all(b2.max_torque_nm > b.max_torque_nm)


def test_inertia_is_physical():
    b = build_body()
    for I in b.link_inertia:
        ev = np.linalg.eigvalsh(I)
        assert np.all(ev > 0)
        assert ev[0] + ev[1] >= ev[2] * (1 - 1e-9)  # triangle inequality of principal moments
    # a capsule's inertia about its axis is smaller than about a perpendicular axis when long
    I = capsule_inertia(1.0, 0.05, 0.4)
    assert I[2] < I[0]
    assert capsule_volume(0.1, 0.0) == pytest.approx(4 / 3 * np.pi * 0.001)


def test_simulated_inertia_floors_light_jointed_links():
    b = build_body()
    sk = b.skeleton
    sim = Sim(b)
    for i in range(sk.n_links):
        I, J = np.diag(b.link_inertia[i]), np.diag(b.simulated_inertia(i))
        jointed = i > 0 and not sk.joint_fixed[i - 1]
        assert np.allclose(J, np.maximum(I, b.inertia_floor_kgm2) if jointed else I)
        pb_index = -1 if i == 0 else sim.joints[list(sim.active).index(i - 1)] if jointed else None
        if pb_index is not None:  # what pybullet simulates is the floored tensor
            got = pb.getDynamicsInfo(sim.uid, pb_index, physicsClientId=sim.cid)[2]
            assert np.allclose(got, J, rtol=1e-4, atol=1e-7)
    neck = sk.link_names.index("neck")
    assert b.link_inertia[neck].max() < b.inertia_floor_kgm2  # the neck is one of the light links
    assert np.diag(b.simulated_inertia(neck)) == pytest.approx([b.inertia_floor_kgm2] * 3)
    assert b.to_dict()["inertia_floor_kgm2"] == b.inertia_floor_kgm2
    sim.close()


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="height"):
        build_body(height_m=3.5)
    with pytest.raises(ValueError, match="mass"):
        build_body(mass_kg=-3)


def test_pybullet_link_frames_match_numpy_fk():
    b = build_body()
    sim = Sim(b)
    sk = b.skeleton
    rng = np.random.default_rng(0)
    st = sim.rest_state(height=2.0)
    rv = rng.normal(0, 0.4, (sk.n_joints, 3))
    rv[sk.joint_fixed] = 0.0  # locked in the simulation
    root_rv = rng.normal(0, 0.5, 3)
    st.base_quat, st.joint_quat = rotvec_to_quat(root_rv), rotvec_to_quat(rv)
    sim.set_state(st)
    R, p = sk.fk(b.shape, st.base_pos, quat_to_matrix(st.base_quat), rotvec_to_matrix(rv))
    pb_index = {n: j for j, n in sim.link_of_pb.items() if j >= 0}
    ls = pb.getLinkStates(
        sim.uid, [pb_index[n] for n in sk.link_names[1:]], computeForwardKinematics=1, physicsClientId=sim.cid
    )
    assert np.abs(np.array([l[4] for l in ls]) - p[1:]).max() < 1e-6
    assert np.abs(np.array([quat_to_matrix(np.array(l[5])) for l in ls]) - R[1:]).max() < 1e-6
    # the state we read back is the state we set
    g = sim.get_state()
    assert np.allclose(g.base_pos, st.base_pos, atol=1e-9)
    assert np.allclose(np.abs(np.sum(g.joint_quat * st.joint_quat, -1)), 1, atol=1e-9)
    sim.close()


def test_at_least_16_actuated_spherical_joints():
    sk = build_body().skeleton
    assert (~sk.joint_fixed).sum() >= 16  # 48 DoF, as in the paper
    sim = Sim(build_body())
    assert len(sim.joints) == (~sk.joint_fixed).sum()
    assert all(pb.getJointInfo(sim.uid, j, physicsClientId=sim.cid)[2] == pb.JOINT_SPHERICAL for j in sim.joints)
    sim.close()


def test_body_dict_is_drawable():
    d = build_body().to_dict()
    assert len(d["links"]) == 19
    assert sum(len(l["capsules"]) for l in d["links"]) >= 20
    assert d["links"][0]["parent"] is None
