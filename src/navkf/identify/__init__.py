"""Accelerometer noise identification from a static log (``navkf identify``).

:mod:`.allan` is the pure fit (overlapping Allan deviation → VRW, Gauss–Markov
bias σ and T_c, with confidence intervals); :mod:`.record` reads a log's static
stretch and refuses what cannot be identified; :mod:`.output` prints, writes the
``[filter]`` TOML and plots. ``docs/identify.md`` describes the method.
"""
