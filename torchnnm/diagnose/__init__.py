"""Model-discrepancy workflow: find where simulation and measurement disagree, name the missing
effect, add it to the model, show the gap shrink.

- :mod:`~torchnnm.diagnose.measurements`, :mod:`~torchnnm.diagnose.simulate`: measured runs on the
  model DOFs and their simulation with the measured excitation;
- :mod:`~torchnnm.diagnose.find`: per band and level discrepancies;
- :mod:`~torchnnm.diagnose.candidates`, :mod:`~torchnnm.diagnose.screening`: the effect library
  (from the element registry) ranked by BIC;
- :mod:`~torchnnm.diagnose.select`, :mod:`~torchnnm.diagnose.even_term`: the shortlist fitted and
  compared, then the second-harmonic test for an asymmetric joint;
- :mod:`~torchnnm.diagnose.fit`, :mod:`~torchnnm.diagnose.update`: output-error fit, updated model file;
- :mod:`~torchnnm.diagnose.report`, :mod:`~torchnnm.diagnose.workflow`: the report and :func:`diagnose`.
"""
from importlib import import_module

# The names are imported on first use (PEP 562), so that the command line registers `diagnose`
# (torchnnm.diagnose.command) without loading torch.
_EXPORTS = {"EFFECT_TYPES": "candidates", "CandidateSpec": "candidates", "candidate_specs": "candidates",
            "GAP_METRIC": "workflow", "DiagnoseConfig": "workflow", "diagnose": "workflow"}

__all__ = ["EFFECT_TYPES", "GAP_METRIC", "CandidateSpec", "DiagnoseConfig", "candidate_specs", "diagnose"]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
