"""Scoring against exact ground truth, the paper's tables in simulation, stress-test sweeps.

- :mod:`validation.score` (+ :mod:`~validation.matching`, :mod:`~validation.stats`):
  refined centres against a dataset's ground truth: bias, errors, rates, mAP50,
  breakdowns, the Cramer-Rao bound beside the error (``moldsim score``);
- :mod:`validation.report` (+ :mod:`~validation.plots`): JSON, CSV, figures, one HTML page;
- :mod:`validation.refine_dataset` (+ :mod:`~validation.frames`, :mod:`~validation.crlb`):
  the refiner run over a dataset's boxes for chosen images, methods and frame counts;
- :mod:`validation.paper_tables` (+ :mod:`~validation.paper_table2`): Tables 2 and 3 of the paper
  (``moldsim paper-tables``);
- :mod:`validation.sweep`: vary scene fields, generate, refine, score, plot (``moldsim sweep``).

It imports both ``simgen`` and ``detector`` (the layers: README.md, pyproject.toml's
``[tool.importlinter]``); heavy libraries are imported where they are used. See
docs/validation.md.
"""
