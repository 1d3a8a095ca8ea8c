"""Test support, not part of the detection pipeline: analytic, area-sampled images with
known answers (:mod:`detector.testing.synthetic`: crosses at exact sub-pixel centres,
edges, lines, textures, non-marker crops; :mod:`detector.testing.synthetic_relief`: relief
crosses and dots seen obliquely) that the tests and the
benchmarks score the refiners against. Nothing in ``detector``'s pipeline imports it
(:mod:`detector.crlb` only cites its crosses in docstrings)."""
