"""Reading a sample's frames whatever its storage layout.

Layouts (``moldsim generate --layout``):

- ``full`` (default): ``raw.png`` is frame 0, ``burst/000.png`` ... frames 1..N-1;
  ``stokes.exr`` float32.
- ``compact``: ``raw.png`` (frame 0, as a camera writes it) and ``mean_e.exr``: the
  noise-free expected electrons behind each polarizer at mosaic resolution (float32,
  the exact input of the sensor's noise); the burst frames are regenerated from it, the
  sample's noise stream ``SeedSequence([seed, index, "noise"])`` and its sensor settings,
  **byte-identical** to the frames a full write stores (the sensor model draws its noise
  block by block from seeds taken from that stream in a fixed order, whatever the thread
  count). ``stokes.exr`` is float16 (relative precision 2^-11 = 4.9e-4, far below one
  frame's shot noise, >= 1 % even at full well; bytes per sample: docs/scale_out.md).
  float16 ends at 65504: where a glint's noise-free S0 is beyond it (16x a 12-bit
  sensor's full scale, a pixel the raw frame reads saturated) the pixel's Stokes vector is
  scaled down to S0 = 65504, which keeps its DoLP and AoLP (:func:`stokes_for_float16`),
  and ``meta.json``'s ``layout.stokes_scaled_pixels`` counts such pixels. (Cast as is, S0
  became +inf beside a finite S1, S2: a DoLP of 0 in the glint.)

The ``detector`` package reads ``raw.png`` + ``burst/*.png`` without the simulator; a
compact sample gives it frame 0 only: read the burst with :func:`read_frames`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from moldsim import dataset_format as fmt
from moldsim.errors import MoldsimError


#: the largest finite float16
FLOAT16_MAX = float(np.finfo(np.float16).max)


def stokes_for_float16(stokes: np.ndarray) -> tuple[np.ndarray, int]:
    """Stokes images made storable as float16 without changing any pixel's polarization.

    Parameters
    ----------
    stokes : (3, H, W) float S0, S1, S2 (any unit; S0 >= sqrt(S1^2 + S2^2)).

    Returns
    -------
    (3, H, W) float32: where ``S0 > FLOAT16_MAX`` the pixel's three values times
    ``FLOAT16_MAX / S0`` (so S0 is the largest float16 and the DoLP and AoLP are kept;
    S1, S2 are then within range too), elsewhere the input; and the number of pixels so
    scaled. Non-finite input stays as it is.
    """
    s = np.asarray(stokes)
    if s.ndim != 3 or s.shape[0] != 3:
        raise ValueError(f"stokes must be (3, H, W), got shape {s.shape}")
    out = s.astype(np.float32, copy=True)
    over = np.isfinite(out[0]) & (out[0] > FLOAT16_MAX)
    n = int(over.sum())
    if n:
        out[:, over] *= np.float32(FLOAT16_MAX) / out[0][over]
        out[0][over] = np.float32(FLOAT16_MAX)  # exactly, whatever the product's rounding
    return out, n


def sample_layout(sample_dir: str | Path) -> str:
    """"full" or "compact", from the sample's ``meta.json``."""
    meta = json.loads((Path(sample_dir) / fmt.META).read_text())
    return (meta.get("layout") or {}).get("name", "full")


def read_frames(sample_dir: str | Path) -> np.ndarray:
    """Every frame of a sample's burst.

    Returns
    -------
    (burst, H, W) uint16 raw mosaics in DN (frame 0 = ``raw.png``).
    """
    import cv2

    from simgen import sensor as sensor_model
    from simgen.scenario import sample_rng
    from simgen.schema import Sensor

    d = Path(sample_dir)
    meta = json.loads((d / fmt.META).read_text())
    raw = cv2.imread(str(d / fmt.RAW), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise MoldsimError(f"{d / fmt.RAW}: cannot read")
    if (meta.get("layout") or {}).get("name", "full") == "full":
        burst = sorted((d / fmt.BURST_DIR).glob(f"*{fmt.FRAME_SUFFIX}")) if (d / fmt.BURST_DIR).is_dir() else []
        return np.stack([raw] + [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in burst])
    from simgen.io import read_exr

    mean_e = read_exr(d / fmt.MEAN_E)["E"]
    sensor = Sensor.model_validate(meta["scene"]["sensor"])
    frames = sensor_model.apply_dofp_sensor(mean_e, sensor, int(meta["camera"]["bit_depth"]),
                                            sample_rng(int(meta["seed"]), int(meta["index"]), "noise"),
                                            frames=sensor.burst)
    if not np.array_equal(frames[0], raw):  # the stored frame vouches for the regenerated ones
        raise MoldsimError(f"{d}: frames regenerated from mean_e.exr differ from raw.png (another moldsim "
                           "version's sensor model, or altered files)")
    return frames

