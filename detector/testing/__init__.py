"""Test support, not part of the detection pipeline: analytic, area-sampled images with
known answers (:mod:`detector.testing.synthetic`: crosses at exact sub-pixel centres,
relief crosses, edges, lines, textures, non-marker crops) that the tests and the
benchmarks score the refiners against. Nothing in ``detector``'s pipeline imports it
(:mod:`detector.crlb` only cites its crosses in docstrings)."""
