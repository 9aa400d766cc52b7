"""Model-discrepancy workflow: find where simulation and measurement disagree, name the missing
effect, add it to the model, show the gap shrink.

- :mod:`~torchnnm.diagnose.measurements`, :mod:`~torchnnm.diagnose.simulate`: measured runs on the
  model DOFs and their simulation with the measured excitation;
- :mod:`~torchnnm.diagnose.find`: per band and level discrepancies;
- :mod:`~torchnnm.diagnose.candidates`, :mod:`~torchnnm.diagnose.screening`: the effect library
  (from the element registry) ranked by BIC;
- :mod:`~torchnnm.diagnose.fit`, :mod:`~torchnnm.diagnose.update`: output-error fit, updated model file;
- :mod:`~torchnnm.diagnose.report`, :mod:`~torchnnm.diagnose.workflow`: the report and :func:`diagnose`.
"""
from .candidates import EFFECT_TYPES, CandidateSpec, candidate_specs
from .workflow import GAP_METRIC, DiagnoseConfig, diagnose

__all__ = ["EFFECT_TYPES", "GAP_METRIC", "CandidateSpec", "DiagnoseConfig", "candidate_specs", "diagnose"]
