import textwrap

import pytest

from moldsim.errors import ConfigError
from moldsim.paths import ROOT
from simgen.scenario import load_scenario, parse_overrides, sample_rng, scenario_from_dict
from simgen.schema import Scene

REPO_SCENES = ["scenes/default.yaml", "scenes/paper.yaml", "scenes/checks/relief_clean.yaml",
               "scenes/checks/relief_heldout.yaml"]


def _write(tmp_path, text):
    p = tmp_path / "s.yaml"
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("path", REPO_SCENES)
def test_shipped_scenarios_load(path):
    sc = load_scenario(ROOT / path)
    assert isinstance(sc.sample(0), Scene)


def test_unknown_key_names_file_and_key(tmp_path):
    p = _write(tmp_path, """
        camera:
          lens: {focal_lenght_mm: 25}
    """)
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg and "camera.lens.focal_lenght_mm" in msg and "unknown key" in msg
    assert "\n" not in msg


def test_impossible_value_names_key(tmp_path):
    p = _write(tmp_path, "pose: {distance_mm: 5000}\n")
    with pytest.raises(ConfigError, match=r"pose\.distance_mm"):
        load_scenario(p)


def test_range_endpoints_are_checked(tmp_path):
    p = _write(tmp_path, "pose: {distance_mm: {range: [500, 2000]}}\n")
    with pytest.raises(ConfigError, match=r"pose\.distance_mm.*range value 2000"):
        load_scenario(p)
    p = _write(tmp_path, "pose: {distance_mm: {range: [600, 500]}}\n")
    with pytest.raises(ConfigError, match="low 600 > high 500"):
        load_scenario(p)
    p = _write(tmp_path, "lighting: {ring: {spectrum: {choice: [white_led, sodium]}}}\n")
    with pytest.raises(ConfigError, match="lighting.ring.spectrum"):
        load_scenario(p)


def test_bad_yaml_and_missing_file(tmp_path):
    p = _write(tmp_path, "pose: {distance_mm: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")


def test_cross_field_rules():
    with pytest.raises(ConfigError, match="even"):
        scenario_from_dict({"camera": {"sensor": {"width_px": 101}}})
    with pytest.raises(ConfigError, match="fillet_mm"):
        scenario_from_dict({"markers": {"geometry": {"bar_width_mm": 0.5, "fillet_mm": 0.3}}})


def test_sampling_is_seeded_per_index():
    sc = scenario_from_dict({"pose": {"distance_mm": {"range": [500, 600]}, "tilt_deg": {"range": [0, 30]}},
                             "markers": {"random": {"count": {"range": [1, 6]}}},
                             "lighting": {"ring": {"spectrum": {"choice": ["white_led", "d65"]}}}})
    a, b = sc.sample(3, seed=7), sc.sample(3, seed=7)
    assert a == b
    draws = [sc.sample(i, seed=7) for i in range(40)]
    dists = [d.pose.distance_mm for d in draws]
    assert len(set(dists)) == 40 and all(500 <= d <= 600 for d in dists)
    assert any(d != int(d) for d in dists)  # a float field draws floats even from integer ends
    counts = {d.markers.random.count for d in draws}
    assert counts <= set(range(1, 7)) and len(counts) > 3 and all(isinstance(c, int) for c in counts)
    assert {d.lighting.ring.spectrum for d in draws} == {"white_led", "d65"}
    assert sc.sample(3, seed=8) != a  # another seed, another scene


def test_streams_are_independent_and_seed_zero_is_a_seed():
    a = sample_rng(0, 0, "scene").random(4)
    b = sample_rng(0, 0, "noise").random(4)
    c = sample_rng(0, 1, "scene").random(4)
    assert not (a == b).any() and not (a == c).any()
    assert (sample_rng(0, 0, "scene").random(4) == a).all()


def test_overrides():
    ov = parse_overrides(["render.spp=64", "pose.distance_mm={range: [700, 800]}"])
    sc = scenario_from_dict({}, overrides=ov)
    s = sc.sample(0)
    assert s.render.spp == 64 and 700 <= s.pose.distance_mm <= 800
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_overrides(["render.spp"])
    with pytest.raises(ConfigError, match="render.sppp"):
        scenario_from_dict({}, overrides={"render.sppp": 3})
