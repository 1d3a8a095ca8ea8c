"""The names the detector's functions take, in pure Python (no numpy): the ``moldsim``
command builds its options' choices from them at start-up, and the modules that
implement them (:mod:`detector.polarimetry`, :mod:`detector.augment`,
:mod:`detector.demosaic`, :mod:`detector.refine`, :mod:`detector.model`) use these.
"""

from __future__ import annotations

#: One polarimetric image: Stokes s0/s1/s2 (DN), dolp (0-1), aolp (degrees), i0..i135 (DN).
SINGLE_IMAGES = ("s0", "s1", "s2", "dolp", "aolp", "i0", "i45", "i90", "i135")
#: What a centre refiner can be run on: one image, or the raw mosaic itself (the relief fit
#: on the mosaic's own pixels, :mod:`detector.refine.mosaic`; "model" with a view only).
REFINE_IMAGES = SINGLE_IMAGES + ("mosaic",)
#: Network input representations (paper Table 1) and their channel counts.
REPRESENTATIONS = {"int3": 3, "int4": 4, "stokes": 3, "hsl": 3, "pauli": 3, "poincare": 3,
                   **{name: 1 for name in SINGLE_IMAGES}}
#: Augmentation modes (paper §3.3, §4.2).
AUGMENT_MODES = ("none", "conventional", "polar", "combined")
#: Demosaicking of a DoFP mosaic.
DEMOSAIC_METHODS = ("superpixel", "bilinear")
#: Centre refiners: ours (least-squares cross-model fit) and the paper's.
REFINE_METHODS = ("model", "hough")
#: Faster R-CNN backbones.
ARCHITECTURES = ("r50", "mobilenet")
