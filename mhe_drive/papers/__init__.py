"""The papers' reproductions: case kinds, reference values and figures written on top of the
drive, estimator and experiment layers.

Each paper is one package, named by its number; an experiment file names a case kind as
``kind = "paper001.horizon_sweep"``, entry ``horizon_sweep`` of the package's ``CASE_KINDS``:

- :mod:`mhe_drive.papers.p000` -- (000) Eull & Preindl: the one-phase-current-sensor
  virtual-flux observer (drive ``eull2020``).
- :mod:`mhe_drive.papers.p001` -- (001) Andersson & Thiringer 2018: the active-flux MHE
  against the active-flux observer (drive ``andersson2018``).
- :mod:`mhe_drive.papers.p002` -- (002) Preindl 2020: direct position and speed estimation
  with selective and output filters (drive ``preindl2020``).

In every package ``reference.py`` holds the paper's tables and values, ``cases.py`` the case
kinds (run functions, parameters, checks) and ``figures.py`` the figures. A case builds its
estimator through :func:`mhe_drive.estimators.registry.make_estimator` from the case's
``estimator_options``, as any experiment does (:mod:`mhe_drive.papers.options`). The
results and the corrections of the papers' printed equations are in ``docs/papers.md``;
how the cases' settings were chosen, in ``docs/notes/paper000.md`` .. ``paper002.md``.
"""
