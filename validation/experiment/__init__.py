"""The paper's 3-D photogrammetric experiment (§4.4, §5.3) in simulation.

Modules: :mod:`.config` (the experiment file's schema), :mod:`.views` (the robot's views,
their simgen scenes, cached renders, measured centres), :mod:`.poses` (flange, eye-hand,
tracker errors), :mod:`.triangulate` (DLT + weighted least squares), :mod:`.metrics`
(mm/m distance errors, bootstrap), :mod:`.run` / :mod:`.driver` (repeats, error budget),
:mod:`.report` (HTML, summary.json). See docs/experiment.md.
"""
