"""The MuJoCo plant: model smoke test, masses, free-joint and actuator conventions, API."""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np
import pytest

from aerial_manip_ros.twin.plant import DEFAULT_MODEL_PATH, PlantState, StateRecorder, TwinPlant

G = 9.81
ETA_FOLDED = np.array([0.0, 0.5, 1.0])


def quat_to_R(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z), written out here as the oracle."""
    w, x, y, z = q_wxyz / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b, both (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def axis_quat(axis: int, angle_rad: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = math.cos(angle_rad / 2)
    q[1 + axis] = math.sin(angle_rad / 2)
    return q


def ee_in_B(eta: np.ndarray) -> np.ndarray:
    """Closed-form end-effector position in B (m) of the brief's kinematic convention."""
    e1, e2, e3 = eta
    reach = 0.13 * math.sin(e2) + 0.13 * math.sin(e2 + e3)
    drop = 0.06 + 0.13 + 0.13 * math.cos(e2) + 0.13 * math.cos(e2 + e3)
    return np.array([math.cos(e1) * reach, math.sin(e1) * reach, -drop])


def set_attitude(plant: TwinPlant, quat_wxyz: np.ndarray) -> None:
    plant.data.qpos[3:7] = quat_wxyz
    mujoco.mj_forward(plant.model, plant.data)


def com_velocity_W(plant: TwinPlant) -> np.ndarray:
    mujoco.mj_forward(plant.model, plant.data)
    mujoco.mj_subtreeVel(plant.model, plant.data)
    return plant.data.subtree_linvel[plant.model.body("base").id].copy()


def arm_holding_torques(plant: TwinPlant) -> np.ndarray:
    """Joint torques (N m) that balance gravity at the current configuration, at rest."""
    return plant.data.qfrc_bias[6:9].copy()


@pytest.fixture
def plant() -> TwinPlant:
    return TwinPlant()


def _keyframe_names() -> list[str]:
    model = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL_PATH))
    return [model.key(k).name for k in range(model.nkey)]


@pytest.mark.twin
def test_model_loads_with_named_elements(plant):
    m = plant.model
    assert plant.n_joints == 3
    assert m.opt.timestep == pytest.approx(0.001)
    assert [m.actuator(a).name for a in range(m.nu)] == [
        "thrust", "torque_x", "torque_y", "torque_z", "joint1", "joint2", "joint3"]
    for site in ("thrust", "imu", "ee"):
        m.site(site)
    assert {m.sensor(s).name for s in range(m.nsensor)} >= {
        "base_pos", "base_quat", "ee_pos", "joint1_pos", "joint3_vel"}
    assert not m.jnt_limited.any()
    assert set(_keyframe_names()) == {"ground", "hover"}


@pytest.mark.twin
@pytest.mark.parametrize("keyframe", _keyframe_names())
def test_every_keyframe_is_a_warning_free_equilibrium_for_1s(plant, keyframe):
    plant.reset(keyframe)
    start = plant.state()
    plant.step(1000)  # raises on any MuJoCo warning
    assert all(w.number == 0 for w in plant.data.warning)
    end = plant.state()
    assert end.t_s == pytest.approx(1.0)
    np.testing.assert_allclose(end.p_W_B, start.p_W_B, atol=1e-3)
    np.testing.assert_allclose(end.eta_rad, start.eta_rad, atol=1e-3)
    np.testing.assert_allclose(end.quat_W_B_wxyz, start.quat_W_B_wxyz, atol=1e-3)


@pytest.mark.twin
def test_masses_and_scales(plant):
    m = plant.model
    assert plant.total_mass_kg() == pytest.approx(3.2, abs=0.01)
    assert m.body_mass[m.body("base").id] == pytest.approx(2.7)
    assert m.body_subtreemass[m.body("link1").id] == pytest.approx(0.5)
    np.testing.assert_allclose(plant.base_inertia_kgm2(), [0.045, 0.045, 0.08])
    scaled = TwinPlant(mass_scale=1.2, inertia_scale=0.8)
    assert scaled.total_mass_kg() == pytest.approx(3.84, abs=0.01)
    assert scaled.model.body_subtreemass[0] == pytest.approx(3.84, abs=0.01)
    np.testing.assert_allclose(scaled.base_inertia_kgm2(), 0.8 * np.array([0.045, 0.045, 0.08]))
    np.testing.assert_allclose(scaled.model.body_inertia[2:], 0.8 * m.body_inertia[2:])


@pytest.mark.twin
def test_only_feet_collide_and_only_with_the_floor(plant):
    m = plant.model
    names = [m.geom(g).name for g in range(m.ngeom)]

    def can_collide(a: int, b: int) -> bool:
        return bool(m.geom_contype[a] & m.geom_conaffinity[b]
                    or m.geom_contype[b] & m.geom_conaffinity[a])

    pairs = {
        frozenset((names[a], names[b]))
        for a, b in itertools.combinations(range(m.ngeom), 2) if can_collide(a, b)
    }
    feet = {n for n in names if n.startswith("foot_")}
    assert len(feet) == 4
    assert pairs == {frozenset((f, "floor")) for f in feet}
    for g in range(m.ngeom):
        if names[g] in feet:
            assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
            assert m.geom_size[g, 0] == pytest.approx(0.015)


def _lowest_z(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> float:
    """Lowest world z (m) of geom g (box, capsule, cylinder, sphere)."""
    R = d.geom_xmat[g].reshape(3, 3)
    size = m.geom_size[g]
    z = d.geom_xpos[g, 2]
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return z - np.abs(R[2]) @ size
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return z - size[0]
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return z - abs(R[2, 2]) * size[1] - size[0]
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return z - abs(R[2, 2]) * size[1] - size[0] * math.sqrt(max(0.0, 1 - R[2, 2] ** 2))
    raise AssertionError(f"unexpected geom type {t} of {m.geom(g).name}")


@pytest.mark.twin
def test_ground_keyframe_touches_the_floor_with_the_feet_and_nothing_else_below(plant):
    m, d = plant.model, plant.data
    plant.reset("ground")
    np.testing.assert_allclose(plant.state().eta_rad, ETA_FOLDED)
    assert plant.ground_height_m() == pytest.approx(d.qpos[2])
    robot = [g for g in range(m.ngeom) if m.geom(g).name != "floor"]
    lowest = {m.geom(g).name: _lowest_z(m, d, g) for g in robot}
    for name, z in lowest.items():
        if name.startswith("foot_"):
            assert z == pytest.approx(0.0, abs=1e-9)
        else:
            assert z > 0.005, f"{name} reaches {z:.4f} m"


@pytest.mark.twin
def test_free_fall_from_hover_accelerates_at_g(plant):
    plant.reset("hover")
    plant.set_wrench(0.0, np.zeros(3))
    plant.set_joint_torques(np.zeros(3))
    plant.step(100)
    s = plant.state()
    t = s.t_s
    assert t == pytest.approx(0.1)
    assert s.v_W_B[2] / t == pytest.approx(-G, rel=1e-3)
    assert s.p_W_B[2] - 1.0 == pytest.approx(-0.5 * G * t * t, rel=2e-2)
    np.testing.assert_allclose(s.v_W_B[:2], 0.0, atol=1e-6)


@pytest.mark.twin
def test_hover_with_arm_hanging_stays_still(plant):
    plant.place([0.5, -0.3, 1.0], 0.8, np.zeros(3))
    start = plant.state()
    plant.set_wrench(plant.total_mass_kg() * G, np.zeros(3))
    plant.step(500)
    s = plant.state()
    np.testing.assert_allclose(s.p_W_B, start.p_W_B, atol=1e-4)
    np.testing.assert_allclose(s.v_W_B, 0.0, atol=1e-4)
    np.testing.assert_allclose(s.omega_B, 0.0, atol=1e-4)
    np.testing.assert_allclose(s.eta_rad, 0.0, atol=1e-4)


@pytest.mark.twin
def test_thrust_acts_along_body_z(plant):
    yaw, roll, thrust_N = 0.7, 0.4, 20.0
    plant.place([0.0, 0.0, 2.0], 0.0, np.zeros(3))
    q = quat_mul(axis_quat(2, yaw), axis_quat(0, roll))  # R = Rz(yaw) Rx(roll)
    set_attitude(plant, q)
    plant.set_wrench(thrust_N, np.zeros(3))
    n = 5
    plant.step(n)
    a_com = com_velocity_W(plant) / (n * plant.timestep_s)
    expected = quat_to_R(q) @ np.array([0.0, 0.0, thrust_N / plant.total_mass_kg()])
    expected[2] -= G
    np.testing.assert_allclose(a_com, expected, atol=2e-3 * np.linalg.norm(expected))
    # The sideways thrust component in W is not along x or y alone: yaw and roll both matter.
    assert abs(expected[0]) > 1.0 and abs(expected[1]) > 1.0


@pytest.mark.twin
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_body_torque_spins_about_that_body_axis(plant, axis):
    yaw, torque_Nm = 0.7, 0.5
    plant.place([0.0, 0.0, 1.0], yaw, np.zeros(3))
    torque = np.zeros(3)
    torque[axis] = torque_Nm
    plant.set_wrench(plant.total_mass_kg() * G, torque)
    plant.step(20)
    s = plant.state()
    omega = s.omega_B
    assert omega[axis] > 0.0
    # no faster than the bare base, no slower than the base with a rigid arm around B
    t = s.t_s
    assert omega[axis] < torque_Nm * t / plant.base_inertia_kgm2()[axis]
    assert omega[axis] > torque_Nm * t / (plant.base_inertia_kgm2()[axis] + 0.1)
    others = np.delete(omega, axis)
    assert np.all(np.abs(others) < 0.02 * omega[axis])
    # omega_B is in B: in W it is about R_W_B e_axis (yaw 0.7 rad), not about the world axis
    omega_W = quat_to_R(s.quat_W_B_wxyz) @ omega
    e_W = quat_to_R(axis_quat(2, yaw))[:, axis]
    assert omega_W @ e_W == pytest.approx(np.linalg.norm(omega_W), rel=1e-3)


@pytest.mark.twin
def test_rests_on_the_feet_after_place_on_ground(plant):
    plant.place([0.3, -0.2, 5.0], 0.4, ETA_FOLDED, on_ground=True)
    start = plant.state()
    assert start.p_W_B[2] == pytest.approx(plant.ground_height_m())
    plant.set_joint_torques(arm_holding_torques(plant))
    plant.step(1000)
    s = plant.state()
    np.testing.assert_allclose(s.p_W_B, start.p_W_B, atol=1e-3)
    np.testing.assert_allclose(s.quat_W_B_wxyz, start.quat_W_B_wxyz, atol=1e-4)
    np.testing.assert_allclose(s.v_W_B, 0.0, atol=1e-4)
    assert plant.data.ncon == 4


@pytest.mark.twin
def test_rests_on_the_feet_with_zero_controls():
    plant = TwinPlant(mass_scale=1.2)
    plant.place([0.0, 0.0, 0.0], 0.0, np.zeros(3), on_ground=True)
    start = plant.state()
    plant.step(1000)
    s = plant.state()
    np.testing.assert_allclose(s.p_W_B, start.p_W_B, atol=1e-3)
    np.testing.assert_allclose(s.v_W_B, 0.0, atol=1e-4)


@pytest.mark.twin
@pytest.mark.parametrize("eta", [np.zeros(3), np.array([0.3, 0.5, 1.0]), np.array([-2, -0.4, 2.5])])
def test_ee_site_matches_the_kinematic_convention(plant, eta):
    p = np.array([0.1, 0.2, 1.5])
    plant.place(p, 0.0, eta)
    q = quat_mul(axis_quat(2, 0.7), quat_mul(axis_quat(0, 0.2), axis_quat(1, -0.3)))
    set_attitude(plant, q)
    s = plant.state()
    np.testing.assert_allclose(s.p_W_E, p + quat_to_R(q) @ ee_in_B(eta), atol=1e-12)
    if not eta.any():
        np.testing.assert_allclose(s.p_W_E, p + quat_to_R(q) @ [0.0, 0.0, -0.45], atol=1e-12)
    # after stepping, p_W_E belongs to the new state, not to the previous step
    plant.set_joint_torques([1.0, -1.0, 1.0])
    plant.step(50)
    s = plant.state()
    np.testing.assert_allclose(
        s.p_W_E, s.p_W_B + quat_to_R(s.quat_W_B_wxyz) @ ee_in_B(s.eta_rad), atol=1e-12)


@pytest.mark.twin
def test_state_is_a_copy(plant):
    s = plant.state()
    assert isinstance(s, PlantState)
    s.p_W_B[:] = 99.0
    plant.step()
    assert plant.state().p_W_B[2] < 1.0


def assert_states_equal(a: PlantState, b: PlantState) -> None:
    assert a.t_s == b.t_s
    for name in ("p_W_B", "quat_W_B_wxyz", "v_W_B", "omega_B", "eta_rad", "eta_dot_rad_s",
                 "p_W_E"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.twin
def test_the_recorder_gives_the_state_of_its_latest_record_once_built(plant):
    plant.reset("hover")
    plant.set_wrench(0.0, [0.0, 0.5, 0.0])  # falls and tilts: every part of the state moves
    plant.set_joint_torques([0.3, -0.3, 0.3])
    recorder = StateRecorder(plant)
    plant.step(20)
    recorder.record()
    recorded = plant.state()
    plant.step(20)  # the plant moves on; the record does not
    state = recorder.state()
    assert_states_equal(state, recorded)
    assert state.t_s == pytest.approx(20 * plant.timestep_s) and recorder.t_s == state.t_s
    assert recorder.state() is state  # built once per record
    recorder.record()
    assert_states_equal(recorder.state(), plant.state())


@pytest.mark.twin
def test_controls_are_clipped_to_ctrlrange(plant):
    plant.set_wrench(1000.0, [10.0, -10.0, 1.0])
    plant.set_joint_torques([9.0, -9.0, 0.5])
    np.testing.assert_allclose(plant.data.ctrl, [80.0, 5.0, -5.0, 1.0, 4.1, -4.1, 0.5])
    plant.set_wrench(-3.0, np.zeros(3))
    assert plant.data.ctrl[0] == 0.0


@pytest.mark.twin
@pytest.mark.parametrize("kwargs, name", [
    ({"timestep_s": 0.0}, "timestep_s"),
    ({"timestep_s": float("nan")}, "timestep_s"),
    ({"mass_scale": -1.0}, "mass_scale"),
    ({"mass_scale": float("inf")}, "mass_scale"),
    ({"inertia_scale": 0}, "inertia_scale"),
    ({"inertia_scale": "1.2"}, "inertia_scale"),
    ({"model_path": "/nonexistent/scene.xml"}, "model_path"),
])
def test_bad_constructor_arguments_raise_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        TwinPlant(**kwargs)


@pytest.mark.twin
@pytest.mark.parametrize("call, name", [
    (lambda p: p.place([0, 0], 0.0, np.zeros(3)), "p_W_B"),
    (lambda p: p.place([0, 0, 1], float("nan"), np.zeros(3)), "yaw_rad"),
    (lambda p: p.place([0, 0, 1], 0.0, np.zeros(2)), "eta_rad"),
    (lambda p: p.set_wrench(float("nan"), np.zeros(3)), "thrust_N"),
    (lambda p: p.set_wrench(10.0, [0, 0, float("inf")]), "torque_B_Nm"),
    (lambda p: p.set_joint_torques([0.0, 0.0]), "tau_Nm"),
    (lambda p: p.step(0), "^n must"),
])
def test_bad_method_arguments_raise_naming_them(plant, call, name):
    with pytest.raises(ValueError, match=name):
        call(plant)


@pytest.mark.twin
def test_unknown_keyframe_lists_the_known_ones(plant):
    with pytest.raises(ValueError, match="cruise.*ground.*hover"):
        plant.reset("cruise")


@pytest.mark.twin
def test_step_raises_on_mujoco_warning(plant, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends the warning to ./MUJOCO_LOG.TXT
    plant.reset("hover")
    plant.data.qvel[0] = float("nan")
    with pytest.raises(RuntimeError, match="warning"):
        plant.step()
