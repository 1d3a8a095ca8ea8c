"""The scene reference (``moldsim schema``): every field documented, defaults as a scene gets them."""

from __future__ import annotations

from moldsim.commands.schema import scene_reference_markdown
from simgen.schema import Scene


def _rows() -> dict[str, list[str]]:
    """field -> [type, default, meaning] of every table row of the reference."""
    rows = {}
    for line in scene_reference_markdown().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        if line.startswith("| `") and len(cells) == 4:
            rows[cells[0].strip("`")] = cells[1:]
    return rows


def _leaf_fields(model, prefix=""):
    """Dotted names of every scalar field, with ``[]`` for the items of a list of models."""
    from moldsim.commands.schema import _item_model
    from pydantic import BaseModel

    for name, f in model.model_fields.items():
        ann = f.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _leaf_fields(ann, f"{prefix}{name}.")
            continue
        yield f"{prefix}{name}"
        if _item_model(ann) is not None:
            yield from _leaf_fields(_item_model(ann), f"{prefix}{name}[].")


def test_every_field_has_a_row_with_a_meaning():
    rows = _rows()
    fields = list(_leaf_fields(Scene))
    assert "markers.explicit[].position_mm" in fields and "lighting.overhead[].power_w" in fields
    assert sorted(rows) == sorted(fields)
    blank = [name for name, (_, _, meaning) in rows.items() if not meaning or meaning.startswith("(")]
    assert blank == []


def test_defaults_are_those_of_a_default_scene():
    rows = _rows()
    scene = Scene()
    # the lens's default distortion is Distortion(k1=-0.02), not the class default 0
    assert scene.camera.lens.distortion.k1 == -0.02
    assert rows["camera.lens.distortion.k1"][1] == "`-0.02`"
    assert rows["panel.size_mm"][1] == f"`{scene.panel.size_mm}`"
    assert rows["pose.look_at_mm"][1] == f"`{scene.pose.look_at_mm}`"
