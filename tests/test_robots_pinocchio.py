"""Mimic joints, locked joints, limits, frames, inverse dynamics and the merged regressor against a live Pinocchio on
example-robot-data's URDFs, at random states, to 1e-10 (both are benchmark extras: skipped where absent).

Pinocchio computes the same mechanics independently: CRBA's M, RNEA's τ, its frame kinematics and Jacobians
(``LOCAL_WORLD_ALIGNED``), ``buildModelFromUrdf(mimic=True)`` and ``buildReducedModel``."""

import warnings
from importlib import metadata
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import multibody as mb

pin = pytest.importorskip("pinocchio")
try:
    ROBOTS = Path(str(metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share/example-robot-data/"
                                                                             "robots")))  # fmt: skip
except metadata.PackageNotFoundError:
    pytest.skip("example-robot-data is not installed", allow_module_level=True)

pytestmark = pytest.mark.filterwarnings("ignore::jaxlagrange.multibody.PhysicalInertiaWarning")
PANDA = str(ROBOTS / "panda_description/urdf/panda.urdf")
TOL = 1e-10


def _close(a, b):
    np.testing.assert_allclose(np.asarray(a), b, rtol=0, atol=TOL * max(1.0, np.abs(b).max()))


def _states(model, count=2, seed=0):
    """``count`` random states ``(q, v, a)``, stacked ``(count, ·)``."""
    rng = np.random.default_rng(seed)
    qs = np.stack([pin.randomConfiguration(model) for _ in range(count)])
    qs[~np.isfinite(qs)] = rng.normal(size=int(np.sum(~np.isfinite(qs))))  # a free flyer's unbounded position
    return qs, rng.normal(size=(count, model.nv)), rng.normal(size=(count, model.nv))


def _full_M(model, data, q):
    M = pin.crba(model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def _batched(f):
    return jax.jit(jax.vmap(f))


def _check_dynamics(robot, model, data, qs, vs, accs):
    M = _batched(lambda q: jl.mass_matrix(robot)(q, jnp.zeros_like(q), 0.0))(qs)
    tau = _batched(mb.inverse_dynamics(robot))(qs, vs, accs)
    for i, (q, v, a) in enumerate(zip(qs, vs, accs)):
        _close(M[i], _full_M(model, data, q))
        _close(tau[i], pin.rnea(model, data, q, v, a))


def _check_frames(robot, model, data, qs, names, T=None):
    for name in names:
        fid = model.getFrameId(name)
        R, p = _batched(mb.frame_placement(robot, name))(qs)
        J = np.asarray(_batched(mb.frame_jacobian(robot, name))(qs))
        for i, q in enumerate(qs):
            pin.computeJointJacobians(model, data, q)
            pin.framesForwardKinematics(model, data, q)
            _close(R[i], data.oMf[fid].rotation)
            _close(p[i], data.oMf[fid].translation)
            _close(J[i] if T is None else J[i] @ T[i], pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED))


@pytest.mark.slow
def test_panda_with_mimic_fingers_matches_pinocchios_mimic_model():
    # the second finger follows the first (mimic="couple" = Pinocchio's mimic=True): same coordinates, limits,
    # CRBA, RNEA and frames (the right finger moves with the mimic joint)
    robot, model = mb.from_urdf(PANDA), pin.buildModelFromUrdf(PANDA, mimic=True)
    data = model.createData()
    assert robot.coords == tuple(model.names)[1:-1] and model.nq == len(robot.coords)
    lim = robot.limits
    for ours, theirs in ((lim.lower, model.lowerPositionLimit), (lim.upper, model.upperPositionLimit),
                         (lim.velocity, model.velocityLimit), (lim.effort, model.effortLimit)):  # fmt: skip
        np.testing.assert_array_equal(ours, theirs)
    qs, vs, accs = _states(model)
    _check_dynamics(robot, model, data, qs, vs, accs)
    _check_frames(robot, model, data, qs, ["panda_hand", "panda_rightfinger"])


@pytest.mark.slow
@pytest.mark.parametrize("path", [mb.bundled_urdf("ur5"), PANDA, str(ROBOTS / "talos_data/robots/talos_left_arm.urdf")])
def test_merged_regressor_equals_compute_joint_torque_regressor(path):
    # fixed links merged into their moving parent: 10 columns per joint, Pinocchio's, column for column, and
    # inertial_vector equals its model.inertias' dynamic parameters
    robot, model = mb.from_urdf(path, mimic="independent"), pin.buildModelFromUrdf(path)
    data = model.createData()
    theta = np.concatenate([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])
    _close(mb.inertial_vector(robot), theta)
    (q,), (v,), (a,) = _states(model, 1)
    _close(mb.regressor(robot)(q, v, a), pin.computeJointTorqueRegressor(model, data, q, v, a))


@pytest.mark.slow
def test_locked_joints_equal_build_reduced_model():
    # the fingers and the last wrist joint locked at given values: the reduced model's CRBA, RNEA and frames
    lock = {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.03, "panda_joint7": 0.4}
    full = pin.buildModelFromUrdf(PANDA)
    q_ref = pin.neutral(full)
    ids = [full.getJointId(name) for name in lock]
    for jid, value in zip(ids, lock.values()):
        q_ref[full.joints[jid].idx_q] = value
    model = pin.buildReducedModel(full, ids, q_ref)
    data = model.createData()
    robot = mb.from_urdf(PANDA, mimic="independent", lock=lock)
    assert robot.coords == tuple(model.names)[1:]
    qs, vs, accs = _states(model)
    _check_dynamics(robot, model, data, qs, vs, accs)
    _check_frames(robot, model, data, qs, ["panda_leftfinger"])


def test_free_base_frame_jacobian_maps_to_pinocchios_velocity():
    # our columns are the 7 coordinate rates of the free joint: with q̇ = T v (ṗ = R v_lin, quaṫ = ½ quat ⊗ (ω, 0)),
    # J T is Pinocchio's (6, nv) Jacobian
    path = mb.bundled_urdf("ur5")
    robot, model = mb.from_urdf(path, floating_base=True), pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer())
    data = model.createData()
    qs, _, _ = _states(model)
    Ts = []
    for q in qs:
        x, y, z, w = q[3:7]
        T = np.zeros((len(robot.coords), model.nv))
        T[:3, :3] = pin.Quaternion(w, x, y, z).toRotationMatrix()
        T[3:7, 3:6] = 0.5 * np.array([[w, -z, y], [z, w, -x], [-y, x, w], [-x, -y, -z]])
        T[7:, 6:] = np.eye(model.nv - 6)
        Ts.append(T)
    _check_frames(robot, model, data, qs, ["tool0"], Ts)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_every_urdf_that_pinocchio_loads_loads():
    # the whole installed example-robot-data set: the same coordinates as Pinocchio's mimic=True model, and, for
    # the smaller robots with mimic joints (what this reads anew), the same mass matrix at a random state; a file
    # Pinocchio refuses is no exception to list
    exceptions, loaded, compared = {}, 0, 0
    for path in sorted(ROBOTS.glob("*/*/*.urdf")) + sorted(ROBOTS.glob("*/*/*/*.urdf")):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = pin.buildModelFromUrdf(str(path), mimic=True)
        except Exception:  # noqa: BLE001 (Pinocchio refuses it: not ours to load)
            continue
        if model.nq == 0:
            # one body and no joint (a drone): Pinocchio builds an empty model, we refuse a robot without motion and
            # load it as a free body
            exceptions[path.name] = "no moving joint: loads with floating_base=True"
            assert len(mb.from_urdf(path, floating_base=True).coords) == 7
            continue
        robot = mb.from_urdf(path)
        mimics = {model.names[i] for i in range(1, model.njoints) if model.joints[i].shortname() == "JointModelMimic"}
        assert robot.coords == tuple(n for n in model.names[1:] if n not in mimics), path
        loaded += 1
        continuous = any(model.joints[i].nq != model.joints[i].nv for i in range(1, model.njoints))
        if not mimics or model.nv > 20 or continuous:
            continue  # continuous joints: Pinocchio's (cos, sin) coordinates; the order check above covers them
        q = pin.randomConfiguration(model)
        q[~np.isfinite(q)] = 0.0
        M = np.asarray(jl.mass_matrix(robot)(jnp.asarray(q), jnp.zeros(model.nv), 0.0))
        _close(M, _full_M(model, model.createData(), q))
        compared += 1
    print(f"loaded {loaded}, mass matrices compared {compared}, exceptions: {exceptions}")
    assert loaded >= 50 and compared >= 3, (loaded, compared, exceptions)
