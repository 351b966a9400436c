"""Tests for numpynerf.fields.tensorf_layout: the per-axis lattice, the per-component ranks and
the renaming of checkpoints saved with stacked lines and planes."""
import numpy as np
import pytest

from numpynerf.fields.tensorf import TensoRFField
from numpynerf.fields.tensorf_layout import (lattice_shape, line_key, per_component,
                                             plane_key, upgrade_layout)


def test_the_lattice_has_whole_cells_on_every_axis():
    assert lattice_shape(33, (1.0, 0.75, 0.25)) == (33, 25, 9)       # 32, 24, 8 cells
    assert lattice_shape(5, (1, 1, 1)) == (5, 5, 5)
    with pytest.raises(ValueError, match="whole number"):
        lattice_shape(5, (1.0, 0.3, 1.0))                             # 1.2 cells along y
    assert per_component(8) == (8, 8, 8) and per_component([4, 4, 16]) == (4, 4, 16)


def test_names_of_lines_and_planes():
    assert [line_key("density", a) for a in range(3)] == [
        "density.line.x", "density.line.y", "density.line.z"]
    assert [plane_key("appearance", a) for a in range(3)] == [
        "appearance.plane.yz", "appearance.plane.xz", "appearance.plane.xy"]


def test_a_checkpoint_of_the_stacked_layout_is_renamed():
    """'density.lines' (3, R, r) and 'density.planes' (3, R, R, r) -> one array each; Adam's
    'm/', 'v/' arrays and 'start/' counts too."""
    field = TensoRFField(5, 1.5, "vm", 2, 3, seed=0)
    density = [k for k in field.grid_keys if k.startswith("density")]
    stacked = {"density.lines": np.stack([field.params[line_key("density", a)]
                                          for a in range(3)]),
               "density.planes": np.stack([field.params[plane_key("density", a)]
                                           for a in range(3)]), "basis": field.params["basis"]}
    upgrade_layout(stacked)
    assert set(stacked) == {"basis"} | set(density)
    for key in stacked:
        np.testing.assert_array_equal(stacked[key], field.params[key])
    adam = {"m/density.lines": np.zeros((3, 5, 2)), "start/density.lines": np.array(7)}
    upgrade_layout(adam, "m/")
    upgrade_layout(adam, "start/")
    assert adam["m/density.line.z"].shape == (5, 2) and int(adam["start/density.line.y"]) == 7
