"""``jl.multibody.identify_from_torques`` against NumPy least squares on Pinocchio's stacked joint-torque
regressor (tests/data/identification/reference.npz, made by make_reference.py beside it with pin installed; this
test needs neither pin nor example-robot-data)."""

import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
import jaxlagrange.multibody as mb
from jaxlagrange._compile_cache import cached  # the program identify_from_torques compiled: no second compile

pytestmark = pytest.mark.timeout(300)

REF = np.load(Path(__file__).parent / "data" / "identification" / "reference.npz")


@pytest.fixture(scope="module")
def ur5():
    return mb.from_urdf(mb.bundled_urdf("ur5"))


@pytest.mark.slow
def test_ur5_torque_identification_matches_least_squares_on_pinocchios_regressor(ur5):
    # the same least-squares problem through two regressors of the UR5 (ours: 10 columns per link in our order
    # and frames; Pinocchio's computeJointTorqueRegressor): the column spaces agree, so the predicted torques, the
    # rank (36 base parameters), the residual variance and the standard errors of predicted torques at
    # held-out states (identifiable combinations of the parameters) agree, whatever the column order
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = mb.identify_from_torques(ur5, REF["q"], REF["v"], REF["a"], REF["tau"])
    assert any(issubclass(w.category, jl.IdentifiabilityWarning) for w in caught)
    k = 10 * len(ur5.tree.bodies)  # 8 bodies: Pinocchio merges the links on fixed joints (60 columns)
    assert k - res.null_space.shape[1] == int(REF["rank"]) == 36
    assert np.isclose(res.residual_variance, float(REF["sigma2"]), rtol=1e-8)
    Y = cached(jax.vmap(mb.regressor(ur5, merge=False)))  # one block per link, as res.params
    fitted = ur5.with_inertials(res.params)
    theta = mb.inertial_vector(fitted, merge=False)
    tau_hat = np.einsum("snk,k->sn", np.asarray(Y(REF["q"], REF["v"], REF["a"])), np.asarray(theta))
    scale = np.abs(REF["tau_hat"]).max()
    np.testing.assert_allclose(tau_hat, REF["tau_hat"], rtol=0, atol=1e-9 * scale)
    n_test = REF["test_q"].shape[0]
    pad = lambda x: np.concatenate([x, REF["q"][n_test:] * 0])  # noqa: E731 (the shapes identify compiled for)
    Yt = np.asarray(Y(pad(REF["test_q"]), pad(REF["test_v"]), pad(REF["test_a"])))[:n_test]  # (N_TEST, n, k)
    np.testing.assert_allclose(np.einsum("snk,k->sn", Yt, np.asarray(theta)), REF["test_tau_hat"], atol=1e-9 * scale)
    links = [ur5.tree.links[i] for i in ur5.tree.bodies]
    for s, j in [(0, 0), (1, 2), (3, 5)]:
        row = jnp.asarray(Yt[s, j])
        se = res.stderr_of(lambda p, row=row: row @ jnp.concatenate([p[name] for name in links]))
        assert np.isclose(se, REF["test_stderr"][s, j], rtol=1e-6), (s, j, se, REF["test_stderr"][s, j])
    # an undetermined parameter has stderr inf
    assert np.isinf(np.concatenate([np.asarray(v) for v in res.stderr.values()])).any()


@pytest.mark.slow
def test_viscous_damping_is_identified_with_the_inertials(ur5):
    # τ = Y θ + diag(q̇) d with exact torques: damping=True returns d exactly (damping is never in the regressor's
    # null space: a joint's velocity column is independent of the inertial ones) and the same torques
    d = np.linspace(0.1, 0.6, 6)
    tau = REF["tau_hat"] + REF["v"] * d
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jl.IdentifiabilityWarning)
        res = mb.identify_from_torques(ur5, REF["q"], REF["v"], REF["a"], tau, damping=True)
    np.testing.assert_allclose(np.asarray(res.params["damping"]), d, rtol=1e-8)
    assert np.all(np.isfinite(np.asarray(res.stderr["damping"])))
    with pytest.raises(ValueError, match=r"identify_from_torques: tau must have shape \(N, 6\)"):
        mb.identify_from_torques(ur5, REF["q"], REF["v"], REF["a"], tau[:, :5])
