"""Helpers shared by the LeafSystems (scalar-type generic)."""

from __future__ import annotations

import numpy as np

from vtc_drake.errors import ConfigError

__all__ = ["clip", "check_n", "float_terms", "model_terms",
           "NO_TIME_DERIVATIVES"]


def _pydrake_binds_with_nanobind() -> bool:
    """pydrake 1.57+ is bound with nanobind (1.51 with pybind11); unknown builds: assume so."""
    try:
        from importlib.metadata import version

        major, minor = (int(x) for x in version("drake").split(".")[:2])
    except Exception:  # noqa: BLE001 - a source build has no distribution metadata
        return True
    return (major, minor) >= (1, 57)


def _no_time_derivatives(self, context, derivatives) -> None:
    """No continuous state: nothing to compute."""


#: ``DoCalcTimeDerivatives = NO_TIME_DERIVATIVES`` in the class body of a LeafSystem without
#: continuous state (when not None). Under nanobind, a Python system that does not override
#: it makes Drake's binding throw and catch a C++ exception inside *every* derivative
#: evaluation of the diagram it is in ("not overridden"): about 2.4 µs each, a third of the
#: 2-joint task's wall time on Drake 1.58. An empty override costs a Python call instead
#: (cheaper there; under pybind11 the lookup is cheap and the override is left out).
NO_TIME_DERIVATIVES = _no_time_derivatives if _pydrake_binds_with_nanobind() else None


def clip(x: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """Per-joint saturation to [-lim, lim]; works for float and AutoDiffXd arrays. A NaN
    command gives zero torque (an amplifier refuses it; the divergence guard then reports
    where it came from)."""
    if x.dtype != object:
        out = np.clip(x, -lim, lim)
        return out if not np.isnan(out).any() else np.where(np.isnan(out), 0.0, out)
    out = x.copy()
    for i in range(len(x)):
        if (x[i] == x[i]) is False:  # a NaN AutoDiffXd (an Expression compares symbolically)
            out[i] = 0.0 * lim[i]
        elif x[i] > lim[i]:
            out[i] = x[i] * 0.0 + lim[i]
        elif x[i] < -lim[i]:
            out[i] = x[i] * 0.0 - lim[i]
    return out


def check_n(name: str, model, n: int) -> None:
    if model.n != n:
        raise ConfigError(f"{name} has {model.n} joints, expected {n}")


def float_terms(model):
    """A float function ``q -> (M(q), ∂M/∂q)`` for ``model``: the compiled closed form of a
    ``ClosedFormPlanarChain``, the compiled kinematic-tree kernel of a ``MultibodyManipulator``
    (:mod:`vtc_drake.servo.kernels`), else the model's own methods. Cached on the model."""
    f = getattr(model, "_vtc_float_terms", None)
    if f is not None:
        return f
    from vtc_drake.models import ClosedFormPlanarChain, MultibodyManipulator
    from vtc_drake.servo import kernels

    if isinstance(model, ClosedFormPlanarChain):
        tables = model.kernel_tables()

        def f(q):
            return kernels.chain_tables_terms(tables, np.asarray(q, float))
    elif isinstance(model, MultibodyManipulator):
        ti, anc, tf = model.kernel_tables()

        def f(q):
            return kernels.tree_terms(ti, anc, tf, np.asarray(q, float))
    else:
        def f(q):
            return (np.asarray(model.mass_matrix(q), float),
                    np.asarray(model.mass_matrix_partials(q), float))
    try:
        model._vtc_float_terms = f
    except AttributeError:  # a model with __slots__: no cache
        pass
    return f


def model_terms(model, q):
    """``(M(q), ∂M/∂q)`` of ``model`` in the scalar type of ``q``: compiled for floats
    (:func:`float_terms`), the model's scalar-generic methods for AutoDiffXd."""
    if np.asarray(q).dtype != object:
        return float_terms(model)(q)
    return model.mass_matrix(q), model.mass_matrix_partials(q)
