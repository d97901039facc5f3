"""Delay certificates for the containment gains (issue 5): ``corral design``.

See ``docs/design.md``.  Modules: :mod:`.interval` (interval arithmetic over
expressions), :mod:`.delays` (phi, gamma), :mod:`.lmi` (the LK certificate),
:mod:`.search` (bisections), :mod:`.paper` (the paper's printed conditions),
:mod:`.spectral` and :mod:`.simulate` (independent cross-checks),
:mod:`.core` (the pipeline) and :mod:`.cli` (I/O).
"""
