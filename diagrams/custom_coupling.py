"""A coupling of your own, plugged into the loop: the standard virtual coupling with the force
sent to the device scaled by ``device_gain`` (force scaling: the hand feels ``g`` times the
coupling force; ``g = 1`` is the built-in virtual coupling exactly).

A coupling is a Drake ``LeafSystem`` with the ports of
:class:`vtc_drake.systems.coupling.Coupling`:

* inputs ``device_state`` ``[q1, q̇1, ...]``, ``proxy_state`` (the proxy's state,
  :func:`vtc_drake.servo.layouts.proxy_layout`), ``human_force``, ``device_pulse`` (the walls'
  onset pulse);
* outputs ``proxy_impedance`` ``[f0, D, K]`` (the proxy's coupling force is
  ``f0 − D v2,k − K q̄2,k``, which the NPMI takes implicitly) and ``device_torque`` (held over
  the tick).

A scenario names it by a function ``module:function``::

    coupling: !CustomCoupling
      system: custom_coupling:make      # this file, with diagrams/ on PYTHONPATH
      parameters: {device_gain: 0.5}

and ``vtc simulate`` / ``vtc analyze`` / :func:`vtc_drake.loop.simulate.simulate` build it
(``build_diagram`` checks its ports; it runs in the modular servo). Written as a
``TemplateSystem`` it is scalar-convertible, so the analysis linearises it like the built-in
ones. Its arithmetic is the built-in coupling's own function
(:func:`vtc_drake.servo.equations.coupling_work`, through :func:`vtc_drake.servo.kernels.impl`).

Run: ``python diagrams/custom_coupling.py [--out DIR] [--quick]``: the contact task with the
built-in coupling and with this one at ``g = 1`` and ``g = 0.5``.
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    import vtc_drake  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.servo import kernels
from vtc_drake.servo.layouts import coupling_layout, proxy_layout
from vtc_drake.systems.common import NO_TIME_DERIVATIVES

NAME = "custom_coupling"


@TemplateSystem.define("ForceScaledCoupling_")
def ForceScaledCoupling_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """The virtual coupling (paper eq 1) with the device torque times ``gain``."""

        if NO_TIME_DERIVATIVES is not None:
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, B, K, bv, period, num_walls, device_state_size, gain, q1_0,
                       converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            n = len(q1_0)
            self._args = (B, K, bv, period, num_walls, device_state_size, gain, q1_0)
            self.B, self.K, self.bv = (np.asarray(x, float) for x in (B, K, bv))
            self.period, self.gain, self.n = float(period), float(gain), n
            self.layout = coupling_layout(n)
            self._proxy = proxy_layout(n, num_walls)
            x0 = np.concatenate([q1_0, q1_0, np.zeros(n)])
            self._xd = self.DeclareDiscreteState(BasicVector_[ScalarT](x0))
            self.DeclareVectorInputPort("device_state", device_state_size)
            self.DeclareVectorInputPort("proxy_state", self._proxy.size)
            self.DeclareVectorInputPort("human_force", n)
            self.DeclareVectorInputPort("device_pulse", n)
            prereq = {self.xd_ticket(), self.get_input_port(0).ticket(),
                      self.get_input_port(1).ticket()}
            self.DeclareVectorOutputPort("proxy_impedance", n + 2 * n * n, self._impedance,
                                         prerequisites_of_calc=prereq)
            self.DeclareVectorOutputPort(
                "device_torque", n, self._torque,
                prerequisites_of_calc={self.xd_ticket(), self.get_input_port(1).ticket(),
                                       self.get_input_port(3).ticket()})
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=self.period, offset_sec=0.0,
                                                    update=self._update)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, *other._args, converter=converter)

        def _work(self, context):
            """``(f0, D, a)`` of the virtual coupling at t_k (the built-in equations)."""
            n = self.n
            xd = context.get_discrete_state(self._xd).CopyToVector()
            q1 = self.get_input_port(0).Eval(context)[:n]
            xp = self.get_input_port(1).Eval(context)
            eq = kernels.impl(xd, q1, xp)
            none = np.zeros(n), np.zeros((n, n)), np.zeros((n, n, n))
            y_dot = (q1 - xd[self.layout.q1]) / self.period
            return eq.coupling_work(False, False, self.B, self.K, self.bv, 1.0,
                                    q1, y_dot, xp[self._proxy.q],
                                    xp[self._proxy.v_rep], none[0], xp[self._proxy.f_wall],
                                    none[1], none[2], none[1], none[2])

        def _impedance(self, context, output):
            f0, D, _ = self._work(context)
            output.SetFromVector(np.concatenate([f0, D.reshape(-1), self.K.reshape(-1)]))

        def _update(self, context, discrete_state):
            n = self.n
            xd = context.get_discrete_state(self._xd).CopyToVector()
            q1 = self.get_input_port(0).Eval(context)[:n]
            discrete_state.get_mutable_vector(self._xd).SetFromVector(
                np.concatenate([q1, xd[self.layout.q1], self._work(context)[2]]))

        def _torque(self, context, output):
            xd = context.get_discrete_state(self._xd).CopyToVector()
            xp = self.get_input_port(1).Eval(context)
            q_bar = 0.5 * (xp[self._proxy.q] + xp[self._proxy.q_prev])
            tau = self.gain * (xd[self.layout.a] + self.K @ q_bar)
            output.SetFromVector(tau + self.get_input_port(3).Eval(context))

    return Impl


ForceScaledCoupling = ForceScaledCoupling_[None]


def make(config, device_model, proxy_model, period, num_walls, device_state_size):
    """The factory a scenario names (``system: custom_coupling:make``): the config's gains and
    ``parameters.device_gain`` (default 1)."""
    n = device_model.n
    B, K, bv = config.matrices(n)
    gain = float(config.parameters.get("device_gain", 1.0))
    return ForceScaledCoupling(B, K, bv, period, num_walls, device_state_size, gain,
                               np.zeros(n))


def run(out_dir, quick: bool = False) -> dict:
    from vtc_drake.config import make_coupling
    from vtc_drake.scenarios import contact_task
    from vtc_drake.loop.simulate import simulate

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    out = {}
    base = contact_task("vc")
    if quick:
        base = base.replace(duration=3.0)
    runs = {"built-in VC": simulate(base)}
    for g in (1.0, 0.5):
        s = base.replace(coupling=make_coupling(
            "custom", system="custom_coupling:make", parameters={"device_gain": g},
            B_vc=base.coupling.B_vc, K_vc=base.coupling.K_vc, b_v=base.coupling.b_v))
        runs[f"custom, device_gain {g:g}"] = simulate(s)
    ref = runs["built-in VC"]
    for name, r in runs.items():
        out[name] = {
            "max |tau_device_cmd| [N m]": float(np.abs(r.tau_device_cmd).max()),
            "max |q_device - q_proxy| [rad]": float(np.abs(r.error).max()),
            "max |q_device - built-in| [rad]": float(np.abs(r.q_device - ref.q_device).max()),
        }
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    return out


if __name__ == "__main__":
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=f"out/{NAME}")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    print(json.dumps(run(a.out, a.quick), indent=1))
