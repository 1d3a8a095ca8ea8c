"""The fast marker detector (docs/fast_detector.md): a small CenterNet-style network on a
coarse S0 + DoLP image, shipped trained in ``assets/detector/``, then the accurate refiner.

* :mod:`detector.fast.prep` - the polarimetry of the hot path (mosaic -> network input; a
  box's full-resolution DoLP), numpy/OpenCV only;
* :mod:`detector.fast.net` - the network, its decoder and checkpoints (torch);
* :mod:`detector.fast.pipeline` - :class:`~detector.fast.pipeline.FastDetector`: mosaic ->
  refined centres, timed per stage;
* :mod:`detector.fast.train` - training (``moldsim train-fast``);
* :mod:`detector.fast.metrics` - recall, false positives per image, the threshold.

torch is imported inside functions only: ``import detector.fast`` works without it.
"""
