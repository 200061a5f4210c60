"""The paper's experiments in silico (Bosio et al., Sec. IV): the layouts flown, each experiment, the findings
table that sets every claim of the paper against the model's prediction and the simulation, the report writer
and its figures.

``scripts/reproduce_paper.py`` is the entry point (its docstring gives the modelling choices); this
sub-package owns everything it runs, one module per concept:

* :mod:`.cases` (readings, panels, channels, the paper's Tables II and III), :mod:`.statistics`
  (means, paired improvements, S2 predictions), :mod:`.options` (the run's settings);
* :mod:`.layouts` (optimal and sub-optimal layouts), :mod:`.flights` (closed loops flown over seeds);
* :mod:`.calibration` (the intensity fitted to the optimal layouts' RMSEs), :mod:`.identify` (the sub-optimal
  layout that best matches the paper's), :mod:`.out_of_sample` (both, before the flights, and their section);
* one module per experiment: :mod:`.rmse_tables` (Tables II and III, wind offset, saturation),
  :mod:`.sensitivity`, :mod:`.step`, :mod:`.added_mass`, :mod:`.circle`, :mod:`.hinf_comparison`,
  :mod:`.validation`, :mod:`.lags` (the claims beyond the model rerun with motor lag, delay and estimate
  noise), and :mod:`.model_limits` (what the linear model cannot reproduce);
* :mod:`.findings` (verdicts), :mod:`.report` (markdown, CSV and JSON written atomically),
  :mod:`.figures`, and :mod:`.run` (every experiment in order).

It depends on the rest of the package; nothing in the package imports it.
"""

from .options import first_line, parse
from .run import run

__all__ = ["first_line", "parse", "run"]
