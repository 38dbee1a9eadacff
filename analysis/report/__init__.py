"""One-call formal analysis of a scenario: :func:`analyze` writes ``report.html`` (what was
analysed, the verdicts with their conditions, then the evidence), ``report.json`` (every
number), ``scenario.yaml`` (the scenario as analysed) and the linear models
(``loop.npz``/``loop.json``).

Layers: :mod:`~analysis.report.compute` (the numbers, a step a function),
:mod:`~analysis.report.verdicts` (the verdict model and its consistency check),
:mod:`~analysis.report.charts` (figures) and :mod:`~analysis.report.page` (the Jinja2 page);
:mod:`~analysis.report.run` runs them in order.
"""

from analysis.report.compute import (
    THRESHOLDS,
    contact_setpoint,
    contacts_at,
    linear_vs_nonlinear,
    passivity_mechanism,
)
from analysis.report.run import analyze
from analysis.report.verdicts import build_verdicts, consistency

__all__ = ["analyze", "contact_setpoint", "contacts_at", "linear_vs_nonlinear",
           "passivity_mechanism", "build_verdicts", "consistency", "THRESHOLDS"]
