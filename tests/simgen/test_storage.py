"""The compact layout: burst frames regenerated on read are byte-identical to a full write's
files; float16 Stokes are the full write's float32 rounded (a glint beyond float16's range
scaled, its polarization kept); a dataset keeps its layout."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from moldsim.errors import MoldsimError
from simgen.io import read_exr, write_png16
from simgen.scenario import scenario_from_dict

TINY = yaml.safe_load((Path(__file__).resolve().parents[1] / "data" / "tiny_scene.yaml").read_text())
SCENE = {**TINY, "sensor": {"burst": 3}}


@pytest.fixture(scope="module")
def pair(tmp_path_factory, renderer):
    """The same seed written in both layouts (2 samples, 3-frame bursts)."""
    from simgen.writer import generate_dataset

    root = tmp_path_factory.mktemp("layouts")
    for layout in ("full", "compact"):
        generate_dataset(scenario_from_dict(SCENE), count=2, seed=11, out=root / layout, progress=False, layout=layout)
    return root / "full", root / "compact"


@pytest.mark.render
def test_regenerated_frames_are_the_full_writes_bytes(pair, tmp_path):
    from simgen.storage import read_frames, sample_layout

    full, compact = pair
    for i in range(2):
        f, c = full / "samples" / f"{i:06d}", compact / "samples" / f"{i:06d}"
        assert sample_layout(c) == "compact" and sample_layout(f) == "full"
        assert not (c / "burst").exists() and (c / "mean_e.exr").is_file()
        frames = read_frames(c)
        assert frames.shape[0] == 3 and frames.dtype == np.uint16
        stored = [f / "raw.png", f / "burst" / "000.png", f / "burst" / "001.png"]
        for k, (frame, path) in enumerate(zip(frames, stored)):
            write_png16(tmp_path / f"{i}-{k}.png", frame)
            assert (tmp_path / f"{i}-{k}.png").read_bytes() == path.read_bytes(), (i, k)
        assert np.array_equal(read_frames(f), frames)  # the full layout's reader: its files
        assert not np.array_equal(frames[1], frames[2])  # independent noise, not one frame copied


@pytest.mark.render
def test_half_float_stokes_are_the_float32_ones_rounded(pair):
    full, compact = pair
    for i in range(2):
        a = read_exr(full / "samples" / f"{i:06d}" / "stokes.exr")
        b = read_exr(compact / "samples" / f"{i:06d}" / "stokes.exr")
        for k in ("S0", "S1", "S2"):
            assert np.array_equal(b[k], a[k].astype(np.float16).astype(np.float32)), k


@pytest.mark.render
def test_compact_dataset_verifies_keeps_its_layout_and_is_smaller(pair):
    from simgen.verify import verify_dataset
    from simgen.writer import generate_dataset

    full, compact = pair
    assert verify_dataset(compact) == []
    with pytest.raises(MoldsimError, match="--layout compact"):
        generate_dataset(scenario_from_dict(SCENE), count=2, seed=11, out=compact, resume=True, progress=False)

    def size(d):
        return sum(p.stat().st_size for p in (d / "samples").rglob("*") if p.is_file())

    assert size(compact) < size(full)


@pytest.mark.render
def test_altered_mean_e_is_caught_by_frame_zero(pair, tmp_path):
    import shutil

    from simgen.io import write_exr
    from simgen.storage import read_frames

    d = tmp_path / "s"
    shutil.copytree(pair[1] / "samples" / "000000", d)
    e = read_exr(d / "mean_e.exr")["E"]
    write_exr(d / "mean_e.exr", {"E": e * np.float32(1.5)})
    with pytest.raises(MoldsimError, match="differ from raw.png"):
        read_frames(d)


def test_a_glint_beyond_half_floats_range_keeps_its_polarization(tmp_path):
    """S0 above 65504 cast to float16 was +inf beside a finite S1, S2 (a DoLP of 0 in the
    glint, seen in 2 of 95 compact training renders): it is scaled down instead."""
    from simgen.io import write_exr
    from simgen.storage import FLOAT16_MAX, stokes_for_float16

    dolp, aolp = np.array([0.3, 0.05, 0.0, 0.8]), np.deg2rad([10.0, -70.0, 0.0, 45.0])
    s0 = np.array([2e5, 7e4, 1e6, 1000.0])  # three beyond float16's range, one within
    stokes = np.stack([s0, s0 * dolp * np.cos(2 * aolp), s0 * dolp * np.sin(2 * aolp)]).reshape(3, 1, 4)
    out, n = stokes_for_float16(stokes)
    assert n == 3 and out.dtype == np.float32
    write_exr(tmp_path / "s.exr", {f"S{k}": out[k] for k in range(3)}, np.float16)
    back = read_exr(tmp_path / "s.exr")
    b = np.stack([back["S0"], back["S1"], back["S2"]])[:, 0]
    assert np.all(np.isfinite(b))
    np.testing.assert_array_equal(b[0], [FLOAT16_MAX, FLOAT16_MAX, FLOAT16_MAX, 1000.0])
    got_dolp = np.hypot(b[1], b[2]) / b[0]
    np.testing.assert_allclose(got_dolp, dolp, atol=2e-3)  # float16: 2^-11 relative
    lit = dolp > 0
    got_aolp = 0.5 * np.arctan2(b[2], b[1])
    np.testing.assert_allclose(got_aolp[lit], aolp[lit], atol=np.deg2rad(0.5))
    untouched, none = stokes_for_float16(stokes[:, :, 3:])
    assert none == 0 and np.array_equal(untouched, stokes[:, :, 3:].astype(np.float32))
    with pytest.raises(ValueError, match="3, H, W"):
        stokes_for_float16(stokes[:2])
