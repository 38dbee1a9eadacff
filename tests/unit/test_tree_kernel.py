"""The compiled kinematic-tree kernel (``kernels.tree_terms``) against Drake's own
``MultibodyPlant``: the mass matrix (``CalcMassMatrix``), its partials (the AutoDiffXd plant),
and the Coriolis term they imply against ``CalcBiasTerm``, on serial arms and on a branched
tree with prismatic, tilted and welded joints."""

from __future__ import annotations

import numpy as np
import pytest

from vtc_drake.models import MODELS_DIR, MultibodyManipulator
from vtc_drake.servo import kernels

RNG = np.random.default_rng(11)


def _link(name, m, com, ixx, iyy, izz, ixy=0.0, ixz=0.0, iyz=0.0):
    return f"""  <link name="{name}">
    <inertial>
      <origin xyz="{com}" rpy="0.1 -0.2 0.3"/>
      <mass value="{m}"/>
      <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/>
    </inertial>
  </link>"""


def _joint(name, kind, parent, child, xyz, rpy, axis):
    return f"""  <joint name="{name}" type="{kind}">
    <parent link="{parent}"/>
    <child link="{child}"/>
    <origin xyz="{xyz}" rpy="{rpy}"/>
    <axis xyz="{axis}"/>
    <limit lower="-10" upper="10" effort="100" velocity="100"/>
  </joint>"""


#: base → a (revolute, tilted axis) → b (prismatic) → c (revolute); a → d (revolute) → e
#: welded to d: a branch, a prismatic joint, a weld, rotated joint frames, full inertias
BRANCHED_URDF = "\n".join([
    '<?xml version="1.0"?>', '<robot name="branched">', '  <link name="base"/>',
    _link("a", 0.9, "0.02 0.01 0.1", 0.02, 0.025, 0.01, 0.001, -0.002, 0.0005),
    _link("b", 0.5, "0.05 0 0.01", 0.004, 0.006, 0.005, 0.0, 0.0004, 0.0),
    _link("c", 0.3, "0 0.03 0.02", 0.002, 0.0015, 0.0025, 0.0002, 0.0, -0.0001),
    _link("d", 0.4, "0.01 0.0 0.04", 0.003, 0.003, 0.001),
    _link("e", 0.2, "0.0 0.02 0.01", 0.0008, 0.0005, 0.0007, 0.0, 0.0001, 0.0),
    _joint("ja", "revolute", "base", "a", "0 0 0.05", "0 0 0", "0 0.6 0.8"),
    _joint("jb", "prismatic", "a", "b", "0.1 0 0.2", "0.3 0 0.1", "1 0 0"),
    _joint("jc", "revolute", "b", "c", "0.15 0 0", "0 0.4 0", "0 1 0"),
    _joint("jd", "revolute", "a", "d", "-0.05 0.02 0.2", "0 0 0.5", "1 0 0"),
    ('  <joint name="je" type="fixed"><parent link="d"/><child link="e"/>'
     '<origin xyz="0 0 0.12" rpy="0.2 0.1 0"/></joint>'),
    "</robot>", ""])


def models():
    branched = MultibodyManipulator(text=BRANCHED_URDF, base_link="base")
    return {
        "arm7": MultibodyManipulator.from_file(MODELS_DIR / "arm7.urdf"),
        "planar7": MultibodyManipulator.from_file(MODELS_DIR / "planar7.urdf"),
        "branched": branched,
        "branched scaled": branched.scaled(0.7),
    }


@pytest.mark.parametrize("name", list(models()))
def test_tree_kernel_equals_drake_mass_matrix_partials_and_bias(name):
    model = models()[name]
    ti, anc, tf = model.kernel_tables()
    n = model.n
    for _ in range(5):
        q = RNG.uniform(-2.0, 2.0, n)
        v = RNG.uniform(-3.0, 3.0, n)
        M, dM = kernels.tree_terms(ti, anc, tf, q)
        M_ref = model.mass_matrix(q)
        dM_ref = model.mass_matrix_partials(q)  # AutoDiffXd through CalcMassMatrix
        assert np.abs(M - M_ref).max() <= 1e-12 * np.abs(M_ref).max()
        assert np.abs(dM - dM_ref).max() <= 1e-11 * np.abs(dM_ref).max()
        Mdot, C = kernels.rate_and_coriolis(dM, v)
        bias = model.calc_bias_term(q, v)  # Drake's recursive C(q, v) v
        assert np.abs(C @ v - bias).max() <= 1e-11 * max(1.0, np.abs(bias).max())
        S = Mdot - 2.0 * C
        assert np.abs(S + S.T).max() <= 1e-12 * max(1.0, np.abs(Mdot).max())
    # the same through the model (and the servo's model_terms)
    q = RNG.uniform(-1.0, 1.0, n)
    np.testing.assert_array_equal(model.terms(q)[0], kernels.tree_terms(ti, anc, tf, q)[0])


def test_tree_tables_describe_the_branches():
    model = models()["branched"]
    ti, anc, tf = model.kernel_tables()
    # six bodies (the base is welded to the world), four joints with velocities
    assert model.n == 4 and ti.shape == (6, 3) and tf.shape == (6, kernels.TREE_COLUMNS)
    assert sorted(ti[:, 1].tolist()) == [0, 0, 1, 1, 1, 2]
    assert (ti[1:, 0] < np.arange(1, 6)).all() and ti[0, 0] == -1  # parents come first
    vel = {name: model.plant.GetJointByName(name).velocity_start()
           for name in ("ja", "jb", "jc", "jd")}
    row = {name: int(np.flatnonzero((ti[:, 2] == vel[name]) & (ti[:, 1] > 0))[0])
           for name in vel}
    welded_e = int(np.flatnonzero(ti[:, 0] == row["jd"])[0])  # e hangs on d by the weld
    assert ti[welded_e, 1] == 0
    assert anc[welded_e].tolist() == [int(j in (vel["ja"], vel["jd"])) for j in range(4)]
    assert anc[row["jc"]].tolist() == [int(j != vel["jd"]) for j in range(4)]
    assert ti[row["jb"], 1] == 2  # the slider


def test_terms_rejects_a_wrong_shape_naming_q():
    model = models()["arm7"]
    with pytest.raises(ValueError, match=r"q has shape \(3,\), expected \(7,\)"):
        model.terms(np.zeros(3))


@pytest.mark.parametrize("name", ["arm7", "branched"])
def test_generic_tree_terms_differentiate_the_kernel(name):
    """The plain copy of the same code (vtc_drake.servo.equations) equals the compiled kernel in float;
    with q as AutoDiffXd its M has the
    kernel's ∂M/∂q as gradient, and its ∂M/∂q has the central differences of the kernel's
    partials as gradient (the second derivatives a linearisation needs)."""
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    from vtc_drake.servo.equations import tree_terms as tree_terms_generic

    model = models()[name]
    ti, anc, tf = model.kernel_tables()
    n = model.n
    q = RNG.uniform(-1.5, 1.5, n)
    M, dM = kernels.tree_terms(ti, anc, tf, q)
    Mg, dMg = tree_terms_generic(ti, anc, tf, q)
    np.testing.assert_allclose(Mg, M, rtol=0, atol=1e-14 * np.abs(M).max())
    np.testing.assert_allclose(dMg, dM, rtol=0, atol=1e-14 * np.abs(dM).max())
    q_ad = InitializeAutoDiff(q).reshape(n)
    M_ad, dM_ad = tree_terms_generic(ti, anc, tf, q_ad)
    np.testing.assert_allclose(ExtractValue(M_ad.reshape(-1)).reshape(n, n), M, atol=1e-14)
    grad = ExtractGradient(M_ad.reshape(-1)).reshape(n, n, n)  # [i, j, k] = ∂M_ij/∂q_k
    np.testing.assert_allclose(np.moveaxis(grad, -1, 0), dM, rtol=0,
                               atol=1e-13 * np.abs(dM).max())
    h = 1e-5
    grad2 = ExtractGradient(dM_ad.reshape(-1)).reshape(n, n, n, n)  # ∂(dM[k]_ij)/∂q_l
    for ell in range(n):
        e = np.zeros(n)
        e[ell] = h
        fd = (kernels.tree_terms(ti, anc, tf, q + e)[1]
              - kernels.tree_terms(ti, anc, tf, q - e)[1]) / (2 * h)
        np.testing.assert_allclose(grad2[..., ell], fd, rtol=0, atol=1e-8 * np.abs(dM).max())
    # and through the model's public methods
    assert np.asarray(model.mass_matrix(q_ad)).dtype == object
    C = model.coriolis_matrix(q_ad, InitializeAutoDiff(np.ones(n)).reshape(n))
    np.testing.assert_allclose(ExtractValue(C.reshape(-1)).reshape(n, n),
                               model.coriolis_matrix(q, np.ones(n)), atol=1e-13)
