"""jl.multibody against a live Pinocchio on example-robot-data's URDFs, where both are installed (they are
benchmark extras: CI uses the committed reference data of tests/test_multibody.py instead). Checks the joint order
on every URDF of the collection (branched trees included) and the xArm 7's mass matrix and damped dynamics."""

from importlib import metadata
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxlagrange as jl

pytestmark = pytest.mark.filterwarnings("ignore::jaxlagrange.multibody.PhysicalInertiaWarning")

pin = pytest.importorskip("pinocchio")
try:
    _DIST = metadata.distribution("example-robot-data")
    ROBOTS = Path(str(_DIST.locate_file("cmeel.prefix/share/example-robot-data/robots")))
except metadata.PackageNotFoundError:
    pytest.skip("example-robot-data is not installed", allow_module_level=True)


def test_coordinates_follow_pinocchios_depth_first_order_on_every_urdf():
    # coords are the moving joints in Pinocchio's order (children by joint name), mimic joints read as their own
    # coordinates as Pinocchio reads them by default, or a clear refusal (a file without links)
    checked = 0
    for path in sorted(ROBOTS.glob("*/urdf/*.urdf")):
        try:
            robot = jl.multibody.from_urdf(path, mimic="independent")
        except ValueError as e:
            assert "no <link>" in str(e), (path, e)
            continue
        model = pin.buildModelFromUrdf(str(path))
        assert robot.coords == tuple(model.names)[1:], path
        checked += 1
    assert checked >= 30


@pytest.mark.slow
def test_xarm7_mass_matrix_and_damped_dynamics():
    path = str(ROBOTS / "xarm_description/urdf/xarm7.urdf")
    robot, model = jl.multibody.from_urdf(path), pin.buildModelFromUrdf(path)
    data = model.createData()
    rng = np.random.default_rng(2)
    q, v = rng.uniform(-np.pi, np.pi, (4, 7)), rng.normal(size=(4, 7))
    d = np.asarray(robot.damping)
    M = jax.jit(jax.vmap(jl.mass_matrix(robot), (0, 0, None)))(q, v, 0.0)
    a = jax.jit(jax.vmap(jl.accelerations(robot), (0, 0, None)))(q, v, 0.0)
    for i in range(4):
        Mp = pin.crba(model, data, q[i])
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        ap = pin.aba(model, data, q[i], v[i], -d * v[i])
        np.testing.assert_allclose(M[i], Mp, rtol=0, atol=1e-10 * np.abs(Mp).max())
        np.testing.assert_allclose(a[i], ap, rtol=0, atol=1e-10 * np.abs(ap).max())
