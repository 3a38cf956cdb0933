"""Phantom from YAML: materials where the thesis phantom has them, overrides, unions, ground truth."""
import pathlib

import numpy as np
import pytest
import yaml

from freehand_us_guide import voxel_state
from freehand_us_guide.simulation.phantom import Material, Phantom, load_phantom
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config"


@pytest.fixture(scope="module")
def phantom():
    return load_phantom(CONFIG / "phantom_thesis.yaml")


def small_spec(**overrides):
    spec = {
        "surface_z": -0.10,
        "bounds": {"min": [-0.02, -0.02, -0.14], "max": [0.02, 0.02, -0.10]},
        "medium": "agar",
        "materials": {"agar": {"speed_of_sound": 1540, "density": 1020},
                      "wood": {"speed_of_sound": 3400, "density": 900, "attenuation": 20.0, "state": "obstacle"},
                      "air": {"speed_of_sound": 343, "density": 1.2}},
        "shapes": [],
    }
    spec.update(overrides)
    return spec


def name_at(phantom, point):
    label = int(phantom.material_at(np.array(point, dtype=float)))
    assert phantom.material_label(phantom.materials[label].name) == label
    return phantom.materials[label].name


def test_thesis_materials_sit_where_the_layout_puts_them(phantom):
    assert name_at(phantom, [0.024, 0.022, -0.144]) == "cube_agar"        # cube centre
    assert name_at(phantom, [-0.026, -0.024, -0.145]) == "potato"         # potato centre
    assert name_at(phantom, [-0.001, 0.003, -0.1245]) == "wood"           # on the rod axis
    assert name_at(phantom, [-0.04, 0.04, -0.13]) == "agar"               # RoI background
    assert name_at(phantom, [0.0615, 0.0, -0.13]) == "acrylic"            # container wall
    assert name_at(phantom, [0.0, 0.0, -0.163]) == "acrylic"              # container bottom
    assert name_at(phantom, [0.0, 0.0, -0.170]) == "air"                  # under the container
    assert name_at(phantom, [0.0, 0.0, -0.0995]) == "air"                 # above the skin
    assert name_at(phantom, [0.0, 0.0, -0.1005]) == "agar"                # just below the skin
    # The phantom repeats its boundary beyond its bounds: agar sideways, air below.
    assert name_at(phantom, [0.2, 0.0, -0.12]) == "agar"
    assert name_at(phantom, [0.0, 0.0, -0.5]) == "air"


def test_later_shapes_override_earlier_ones(phantom):
    assert name_at(phantom, [0.030, 0.015, -0.150]) == "void"   # air hole inside the cube
    # The rod rests on the cube: wood just above its top face, cube just below.
    on_cube = np.array([0.0277, 0.0306])  # rod axis over the cube
    assert name_at(phantom, [*on_cube, -0.1275]) == "wood"
    assert name_at(phantom, [*on_cube, -0.1290]) == "cube_agar"


def test_thesis_objects_lie_inside_the_roi(phantom):
    roi = VoxelMap(RoiConfig())
    lo, hi = roi.origin, roi.origin + np.asarray(roi.shape) * roi.voxel_size
    for name in ("cube", "potato", "rod"):
        shape = phantom.shapes[phantom.region_names.index(name) - 1]
        shape_lo, shape_hi = shape.bounds()
        assert np.all(shape_lo >= lo - 1e-9) and np.all(shape_hi <= hi + 1e-9), name
    rod = phantom.shapes[phantom.region_names.index("rod") - 1]
    # Diagonal from one corner region to the opposite one.
    assert rod.start[0] < -0.05 and rod.start[1] < -0.04 and rod.end[0] > 0.05 and rod.end[1] > 0.05


def test_union_and_rotation_from_dict():
    spec = small_spec(shapes=[
        {"name": "lump", "type": "union", "material": "wood", "members": [
            {"type": "sphere", "center": [-0.005, 0.0, -0.12], "radius": 0.003},
            {"type": "box", "center": [0.005, 0.0, -0.12], "size": [0.004, 0.002, 0.002], "rpy": [0, 0, np.pi / 2]}]}])
    phantom = Phantom.from_dict(spec)
    assert name_at(phantom, [-0.005, 0.0, -0.12]) == "wood"
    assert name_at(phantom, [0.0, 0.0, -0.12]) == "agar"
    # The box turned by 90° about z is 4 mm long along y, 2 mm along x.
    assert name_at(phantom, [0.005, 0.0015, -0.12]) == "wood"
    assert name_at(phantom, [0.0065, 0.0, -0.12]) == "agar"


ROD = {"type": "cylinder", "start": [0, 0, -0.12], "end": [0.01, 0, -0.12], "radius": 0.002, "material": "wood"}


@pytest.mark.parametrize("change, message", [
    ({"medium": "steel"}, "parameter 'medium' = 'steel': one of the materials ['agar', 'air', 'wood']"),
    ({"shapes": [{"type": "torus", "material": "agar"}]}, "parameter 'shapes/0/type' = 'torus': one of box, "),
    ({"materials": {"agar": {"speed_of_sound": -1.0}, "air": {}}},
     "parameter 'materials/agar/speed_of_sound' = -1.0: > 0 m/s"),
    ({"materials": {"agar": {"colour": 3}, "air": {}}}, "parameter 'materials/agar/colour' = 3: unknown"),
    # The tester's cases (issue 17): a traceback and a typo accepted silently.
    ({"materials": {"agar": {"attenuation": "high"}, "air": {}}},
     "parameter 'materials/agar/attenuation' = 'high': a number"),
    ({"speckle_sed": 3}, "parameter 'speckle_sed' = 3: unknown; known: above, bounds, materials, medium, name, "),
    # Every level, optional keys included.
    ({"speckle_seed": 1.5}, "parameter 'speckle_seed' = 1.5: a whole number"),
    ({"above": 0}, "parameter 'above' = 0: a text"),
    ({"surface_z": None}, "parameter 'surface_z' = None: a number"),
    ({"bounds": {"min": [0, 0, -0.1]}}, "parameter 'bounds/max' is missing: a list of 3 numbers"),
    ({"bounds": {"min": [-0.02, -0.02, -0.14], "max": [0.02, 0.02], "mid": 0}}, "parameter 'bounds/mid' = 0: unknown"),
    ({"materials": {"agar": []}}, "parameter 'materials/agar' = []: a section with keys"),
    ({"materials": {"agar": {"name": "gel"}, "air": {}}}, "parameter 'materials/agar/name' = 'gel': unknown"),
    ({"materials": {}}, "parameter 'materials' = {}: at least one material"),
    ({"shapes": {"rod": ROD}}, "parameter 'shapes' = {'rod': "),
    ({"shapes": ["rod"]}, "parameter 'shapes/0' = 'rod': a section of keys"),
    ({"shapes": [ROD, {**ROD, "raduis": 0.002}]}, "parameter 'shapes/1/raduis' = 0.002: unknown; known: end, "),
    ({"shapes": [{**ROD, "rpy": [0, 0, 1]}]}, "parameter 'shapes/0/rpy' = [0, 0, 1]: unknown"),   # a rod ignored it
    ({"shapes": [{**ROD, "end": ROD["start"]}]}, "parameter 'shapes/0/end' = [0.0, 0.0, -0.12]: a point other than"),
    ({"shapes": [{**ROD, "radius": 0}]}, "parameter 'shapes/0/radius' = 0.0: > 0 m"),
    ({"shapes": [{k: v for k, v in ROD.items() if k != "material"}]}, "parameter 'shapes/0/material' is missing"),
    ({"shapes": [{**ROD, "material": "steel"}]}, "parameter 'shapes/0/material' = 'steel': one of the materials"),
    ({"shapes": [{"type": "box", "center": [0, 0, -0.12], "size": [0.01, "a", 0.01], "material": "wood"}]},
     "parameter 'shapes/0/size' = [0.01, 'a', 0.01]: a list of 3 numbers"),
    ({"shapes": [{"type": "sphere", "center": [0, 0, -0.12], "radius": 0.003, "rpy": [0, 0, 1], "material": "wood"}]},
     "parameter 'shapes/0/rpy' = [0, 0, 1]: unknown; known: center, material, name, radius, type"),
    ({"shapes": [{"type": "union", "material": "wood", "members": []}]}, "parameter 'shapes/0/members' = []: at least"),
    ({"shapes": [{"type": "union", "material": "wood", "members": [ROD]}]},
     "parameter 'shapes/0/members/0/material' = 'wood': not for a union member"),
    ({"shapes": [{"type": "union", "material": "wood", "members": [
        {"type": "ellipsoid", "center": [0, 0, -0.12], "radii": [0.01, 0.0, 0.01]}]}]},
     "parameter 'shapes/0/members/0/radii' = [0.01, 0.0, 0.01]: > 0 m each"),
])
def test_invalid_phantoms_are_rejected_by_name(change, message):
    with pytest.raises(ValueError) as error:
        Phantom.from_dict(small_spec(**change))
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


def test_a_phantom_file_error_names_the_file_and_the_key(tmp_path):
    path = tmp_path / "phantom.yaml"
    path.write_text(yaml.safe_dump(small_spec(speckle_sed=3)))
    with pytest.raises(ValueError, match=f"^phantom {path}: parameter 'speckle_sed' = 3: unknown"):
        load_phantom(path)
    path.write_text("surface_z: -0.1\nbounds: {min: [0, 0\n")
    with pytest.raises(ValueError, match=f"^phantom {path}: not valid YAML: ") as error:
        load_phantom(path)
    assert "\n" not in str(error.value)


def test_material_validate_names_the_parameter():
    with pytest.raises(ValueError, match="specular"):
        Material("x", specular=1.5).validate()
    assert Material("water", speed_of_sound=1480, density=1000).impedance == pytest.approx(1.48e6)


def test_voxel_states_count_the_cube_and_rod(phantom):
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    states = phantom.voxel_states(voxel_map)
    assert states.shape == voxel_map.shape
    inclusion = np.count_nonzero(states == voxel_state.INCLUSION)
    obstacle = np.count_nonzero(states == voxel_state.OBSTACLE)
    cube_voxels = 0.032 ** 3 / 0.002 ** 3                     # 4096, less the rod resting on it
    rod_voxels = np.pi * 0.0035 ** 2 * np.hypot(0.11, 0.106) / 0.002 ** 3
    assert 0.9 * cube_voxels <= inclusion <= 1.02 * cube_voxels
    assert 0.75 * rod_voxels <= obstacle <= 1.25 * rod_voxels
    assert np.count_nonzero(states == voxel_state.UNKNOWN) == 0
    # The potato is background ground truth, as the thesis never segmented it.
    index = voxel_map.index_of(np.array([-0.026, -0.024, -0.145]))[0]
    assert states.ravel()[index] == voxel_state.BACKGROUND


def test_region_grid_matches_the_analytic_shapes(phantom):
    volume = phantom.region_volume(2.5e-4)
    assert phantom.region_volume(2.5e-4) is volume  # built once
    rng = np.random.default_rng(4)
    cells = np.stack([rng.integers(0, n, 20000) for n in volume.data.shape], axis=1)
    centres = volume.origin + (cells + 0.5) * volume.voxel_size
    gridded = volume.data[cells[:, 0], cells[:, 1], cells[:, 2]]
    assert np.mean(gridded == phantom.region_at(centres)) == 1.0
    assert volume.origin[2] + volume.data.shape[2] * volume.voxel_size == pytest.approx(phantom.surface_z)
