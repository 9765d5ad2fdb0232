"""``navkf tune``: the filter's noise parameters by maximum likelihood of its innovations.

:mod:`.likelihood` (one log, one run of the filter), :mod:`.params` (what is fitted,
where it lives in ``[filter]``), :mod:`.fit` (SciPy's L-BFGS-B, the Hessian, the
refusals), :mod:`.output` (text, TOML, PNGs). See docs/tune.md.
"""

from navkf.tune.fit import TuneError, TuneResult, tune

__all__ = ["TuneError", "TuneResult", "tune"]
