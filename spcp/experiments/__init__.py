"""The paper's experiments, on top of the core: they wire the virtual booth, the core and the
figures together.

- :mod:`spcp.experiments.data`: the booth captures and the Eq. 7-13 datasets of the paper's
  groups, and SPCP-ANN trained on them (the stages ``booth``, ``datasets``, ``model*``).
- :mod:`spcp.experiments.comparison`: the seven-model comparison of Tables 3, 4 and 6 and
  Fig. 13.
- :mod:`spcp.experiments.paper_figures`: Figs. 11, 12, 14 and 15 from those runs.
- :mod:`spcp.experiments.lure_cases`: the lure optimization cases of Figs. 16-18.
- :mod:`spcp.experiments.run_outputs`: the files of one optimization run (``spcp optimize``).

The core (capture ... optimize) never imports this package, :mod:`spcp.booth` or
:mod:`spcp.figures`; :mod:`spcp.experiments.reproduce` only orders these experiments' stages.
"""
