"""B-mode renderer: the appearance the planner relies on, physics effects and geometry."""
import pathlib
from dataclasses import replace

import numpy as np
import pytest
from scipy.ndimage import maximum_filter

from freehand_us_guide.config import from_mapping
from freehand_us_guide.geometry import ImageGeometry, rot_y, upright_probe_pose
from freehand_us_guide.simulation.bmode import BModeSimulator, RendererConfig, visible_mask
from freehand_us_guide.simulation.phantom import Phantom, load_phantom
from freehand_us_guide.simulation.realism import rod_regions
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config"
SKIN = -0.10
GEOMETRY = ImageGeometry()
S = GEOMETRY.spacing_u  # square pixels
# The appearance at nominal gain; the session's gain offset and TGC error are tested on their own.
NOMINAL = RendererConfig(gain_jitter=0.0, tgc_jitter=0.0)
GREY_PER_DB = 255.0 / NOMINAL.dynamic_range


@pytest.fixture(scope="module")
def phantom():
    return load_phantom(CONFIG / "phantom_thesis.yaml")


@pytest.fixture(scope="module")
def sim(phantom):
    return BModeSimulator(phantom, GEOMETRY, NOMINAL)


def column(x_in_probe: float) -> int:
    return int(round(x_in_probe / S + (GEOMETRY.columns - 1) / 2.0))


def row(depth: float) -> float:
    return depth / GEOMETRY.spacing_v


def rod_x_at(phantom, y: float) -> float:
    rod = phantom.shapes[phantom.region_names.index("rod") - 1]
    t = (y - rod.start[1]) / (rod.end[1] - rod.start[1])
    return float(rod.start[0] + t * (rod.end[0] - rod.start[0]))


def interface_phantom(rpy) -> Phantom:
    """Agar with a box whose inside scatters like the agar, so only its surface echo shows."""
    return Phantom.from_dict({
        "surface_z": SKIN,
        "bounds": {"min": [-0.035, -0.035, -0.17], "max": [0.035, 0.035, SKIN]},
        "medium": "agar",
        "materials": {"agar": {"speed_of_sound": 1540, "density": 1020, "backscatter": 0.01},
                      "stiff": {"speed_of_sound": 1700, "density": 1100, "backscatter": 0.01,
                                "specular": 0.8, "diffuse": 0.3},
                      "air": {"speed_of_sound": 343, "density": 1.2}},
        "shapes": [{"type": "box", "center": [0.0, 0.0, -0.135], "size": [0.03, 0.03, 0.03],
                    "rpy": list(rpy), "material": "stiff"}],
    })


def test_image_type_and_background_speckle(sim):
    image = sim.render(upright_probe_pose(-0.02, 0.045, SKIN, 0.0))  # agar only, above the bottom
    assert image.dtype == np.uint8 and image.shape == (459, 394)
    background = image[10:380].astype(float)
    assert 20.0 <= background.mean() <= 30.0
    assert np.mean(maximum_filter(background, size=5) < 60) >= 0.8
    # TGC holds the brightness with depth.
    assert abs(background[:120].mean() - background[-120:].mean()) < 5.0
    bottom = int(round(row(0.060)))  # container bottom: top of the acrylic at z = −0.16
    assert image[bottom - 2:bottom + 3].max(axis=0).mean() > 200


def test_cube_interior_is_bright(sim):
    # Image plane x = 0.024 across the cube (probe x along map y), beside the rod's shadow.
    image = sim.render(upright_probe_pose(0.024, 0.0, SKIN, np.pi / 2))
    interior = image[int(row(0.031)):int(row(0.058)), column(0.010):column(0.018)]
    assert interior.mean() >= 90


def test_rod_surface_and_shadow(sim, phantom):
    y = 0.045
    probe_x = 0.03
    image = sim.render(upright_probe_pose(probe_x, y, SKIN, 0.0)).astype(float)
    u = column(rod_x_at(phantom, y) - probe_x)
    top_row = int(round(row(SKIN - (-0.1245 + 0.0035))))
    centre = image[top_row - 4:top_row + 12, u - 3:u + 4]
    bright_rows = np.count_nonzero(np.all(centre >= 200, axis=1))
    assert bright_rows * GEOMETRY.spacing_v >= 0.5e-3
    shadow_rows = slice(int(row(0.035)), int(row(0.055)))
    shadow = image[shadow_rows, u - 10:u + 11].mean()
    beside = image[shadow_rows, u - 100:u - 60].mean()
    assert shadow <= 10.0
    assert shadow < 0.2 * beside


def test_air_hole_is_a_bright_rimmed_dark_spot(sim):
    # hole1: centre (−0.035, 0.030, −0.118), radius 1.2 mm, in the plane y = 0.030.
    profile = sim.render(upright_probe_pose(-0.035, 0.030, SKIN, 0.0))[:, 194:200].astype(float).mean(axis=1)
    top = int(round(row(0.018 - 0.0012)))
    assert profile[top - 1:top + 2].max() >= 150
    # Sound is slower in the hole, so it looks deeper than it is (1540 / 1100).
    apparent_bottom = top + int(round(row(0.0024 * 1540.0 / 1100.0)))
    assert profile[top + 8:apparent_bottom - 2].mean() < 10
    assert profile[apparent_bottom - 2:apparent_bottom + 3].max() >= 150


def test_potato_has_a_bright_surface_and_attenuates(sim, phantom):
    pose = upright_probe_pose(-0.040, -0.024, SKIN, np.pi / 2)
    image = sim.render(pose).astype(float)
    potato, wood = phantom.material_label("potato"), phantom.material_label("wood")
    surface, shallow, deep = [], [], []
    for u in range(0, GEOMETRY.columns, 3):
        pixels = GEOMETRY.pixel_to_probe(np.full(GEOMETRY.rows, u), np.arange(GEOMETRY.rows))
        labels = phantom.material_at(pixels @ pose[:3, :3].T + pose[:3, 3])
        inside = np.flatnonzero(labels == potato)
        if inside.size == 0 or (labels == wood).any():  # no potato, or in the rod's shadow
            continue
        entry = inside[0]
        surface.append(image[entry - 2:entry + 3, u].max())
        shallow.append(image[entry + 5:entry + 25, u].mean())
        deep.append(image[entry + 60:entry + 100, u].mean())
    assert len(surface) > 20
    assert np.median(surface) >= 130
    assert np.mean(deep) < 0.25 * np.mean(shallow)


def test_grazing_side_is_dimmer_than_normal_top():
    top_image = BModeSimulator(interface_phantom([0, 0, 0])).render(upright_probe_pose(0, 0, SKIN, 0.0))
    tilted = interface_phantom([0, np.radians(15.0), 0])
    tilted_image = BModeSimulator(tilted).render(upright_probe_pose(0, 0, SKIN, 0.0))
    box = tilted.shapes[0]
    top_normal_echo, side_echo = [], []
    for u in range(0, GEOMETRY.columns, 4):
        x = (u - (GEOMETRY.columns - 1) / 2.0) * S
        depths = GEOMETRY.row_depths()
        points = np.stack([np.full_like(depths, x), np.zeros_like(depths), SKIN - depths], axis=1)
        for image, phantom, sink in ((top_image, None, top_normal_echo), (tilted_image, tilted, side_echo)):
            shape = box if phantom is not None else interface_phantom([0, 0, 0]).shapes[0]
            inside = np.flatnonzero(shape.contains(points))
            if inside.size == 0:
                continue
            entry = inside[0]
            cosine = abs(shape.normal(points[entry])[2])
            if phantom is None and cosine > 0.99:
                sink.append(image[entry - 2:entry + 3, u].max())
            if phantom is not None and cosine < 0.3:  # enters through the side: ≥ 73° incidence
                sink.append(image[entry - 2:entry + 3, u].max())
    assert len(top_normal_echo) > 20 and len(side_echo) > 5
    assert np.median(side_echo) < np.median(top_normal_echo) - 40


def test_speckle_is_fixed_in_the_phantom(sim):
    pose = upright_probe_pose(-0.02, 0.045, SKIN, 0.3)
    first = sim.render(pose)
    sim.render(upright_probe_pose(0.01, -0.02, SKIN, 1.0))  # another frame in between
    assert np.array_equal(first, sim.render(pose))
    # A second simulator from a freshly loaded phantom sees the same tissue the same way.
    other = BModeSimulator(load_phantom(CONFIG / "phantom_thesis.yaml"), GEOMETRY, NOMINAL)
    assert np.array_equal(first, other.render(pose))

    def correlation(a, b):
        return np.corrcoef(a[10:380].ravel().astype(float), b[10:380].ravel().astype(float))[0, 1]

    elevation = pose.copy()
    elevation[:3, 3] += 1e-4 * pose[:3, 1]          # 0.1 mm out of plane
    assert correlation(first, sim.render(elevation)) > 0.8
    far = pose.copy()
    far[:3, 3] += 5e-3 * pose[:3, 1]
    assert correlation(first, sim.render(far)) < 0.2
    lateral = pose.copy()
    lateral[:3, 3] += 10 * S * pose[:3, 0]           # 10 columns along the array
    assert correlation(first[:, 10:], sim.render(lateral)[:, :-10]) > 0.8


@pytest.mark.parametrize("press", [0.0, 0.005])
def test_cube_top_appears_at_the_predicted_row(sim, press):
    # Plane y = 0.03 crosses the cube top left of the rod.
    probe_x = 0.015
    image = sim.render(upright_probe_pose(probe_x, 0.030, SKIN - press, 0.0)).astype(float)
    profile = image[:, column(0.010 - probe_x):column(0.020 - probe_x)].mean(axis=1)
    predicted = row((SKIN - press) - (-0.128))
    found = np.argmax(profile[100:260] > 70) + 100
    assert abs(found - predicted) <= 2


def test_elevation_move_shifts_the_slanted_rod_by_the_predicted_columns(sim, phantom):
    def rod_column(y):
        image = sim.render(upright_probe_pose(0.03, y, SKIN, 0.0)).astype(float)
        bright = image[100:180].max(axis=0) >= 200
        return np.mean(np.flatnonzero(bright))

    shift = rod_column(0.045) - rod_column(0.035)
    predicted = (rod_x_at(phantom, 0.045) - rod_x_at(phantom, 0.035)) / S
    assert predicted > 60
    assert abs(shift - predicted) <= 2


def test_no_coupling_gives_a_blank_image(sim):
    assert not sim.render(upright_probe_pose(0.0, 0.0, SKIN + 1.5e-3, 0.0)).any()
    assert sim.render(upright_probe_pose(0.0, 0.0, SKIN + 0.5e-3, 0.0)).mean() > 10
    # Rocked about the elevation axis, the lifted end of the array goes blank.
    rocked = upright_probe_pose(0.0, 0.045, SKIN, 0.0)
    rocked[:3, :3] = rocked[:3, :3] @ rot_y(0.2)
    image = sim.render(rocked)
    assert not image[:, :100].any() and image[:, -100:].mean() > 10


def test_curvilinear_fan(phantom):
    geometry = ImageGeometry(kind="curvilinear", radius=0.04, fan_angle=np.radians(60.0))
    image = BModeSimulator(phantom, geometry).render(upright_probe_pose(-0.02, 0.045, SKIN, 0.0))
    mask = geometry.fan_mask()
    assert not image[~mask].any()
    assert image[mask].mean() > 15


def test_the_visible_mask_stops_at_an_obstacle():
    phantom = Phantom.from_dict({
        "surface_z": SKIN,
        "bounds": {"min": [-0.07, -0.07, -0.17], "max": [0.07, 0.07, SKIN]},
        "medium": "agar",
        "materials": {"agar": {}, "wood": {"state": "obstacle"}, "air": {"density": 1.2, "speed_of_sound": 343}},
        "shapes": [{"type": "box", "center": [-0.04, 0.0, -0.112], "size": [0.08, 0.14, 0.004],
                    "material": "wood"}],  # slab under x < 0, z −0.114..−0.110
    })
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    pose = upright_probe_pose(0.0, 0.001, SKIN, 0.0)  # image plane through voxel centres iy = 30
    seen = visible_mask(phantom, voxel_map, pose, GEOMETRY)
    x, _, z = voxel_map.axis_centers()
    assert not np.delete(seen, 30, axis=1).any()
    plane = seen[:, 30, :]
    clear = (x > 0.002) & (x < 0.027)
    shaded = (x < -0.002) & (x > -0.027)
    assert plane[clear].all()
    assert plane[np.ix_(shaded, z > -0.110)].all()        # above the slab, and its top voxel
    assert not plane[np.ix_(shaded, z < -0.1145)].any()   # under it
    assert not plane[np.abs(x) > 0.031].any()             # outside the footprint
    lifted = upright_probe_pose(0.0, 0.001, SKIN + 2e-3, 0.0)
    assert not visible_mask(phantom, voxel_map, lifted, GEOMETRY).any()


def test_renderer_config_validation():
    with pytest.raises(ValueError, match="scan_lines"):
        RendererConfig(scan_lines=1).validate()
    with pytest.raises(ValueError, match="unknown"):
        from_mapping(RendererConfig, {"brightness": 3}, "renderer")
    assert from_mapping(RendererConfig, {"frequency": "5.0e6"}, "renderer").frequency == 5.0e6


def _rod_frame(sim, phantom, y=0.045):
    """A frame with the rod 12 mm right of the image centre and its ground-truth regions."""
    pose = upright_probe_pose(rod_x_at(phantom, y) - 0.012, y, SKIN, 0.0)
    return sim.render(pose).astype(float), rod_regions(phantom, GEOMETRY, pose)


def test_rod_shadow_is_a_dim_noise_floor_not_black(sim, phantom):
    # Real shadow under a vertebral arch (SpinePhantomFreehand frame 10, docs/simulation.md):
    # median 2, 20 % zeros, median 0–1 at 25–37 mm rising to 4 at 47 mm.
    image, regions = _rod_frame(sim, phantom)
    shadow, tissue = image[regions["shadow"]], image[regions["tissue"]]
    assert shadow.size > 5000 and tissue.size > 50000
    assert 1.0 <= np.median(shadow) < np.median(tissue) / 2.0
    assert 0.05 <= np.mean(shadow == 0) <= 0.5
    assert np.percentile(shadow, 95) < np.median(tissue)
    # Receiver noise under the TGC: the floor rises with depth.
    rows = np.nonzero(regions["shadow"])[0] * GEOMETRY.spacing_v
    shallow = shadow[(rows > 0.027) & (rows < 0.040)]
    deep = shadow[rows > 0.060]
    assert np.median(shallow) <= 2.0 and np.median(deep) >= np.median(shallow) + 2.0
    # Without noise, ghosts and side lobes the shadow is black.
    clean = BModeSimulator(phantom, GEOMETRY, replace(NOMINAL, noise_floor=-60.0, thermal_noise_depth=1.0,
                                                      reverberations=0, side_lobe=-200.0))
    image, _ = _rod_frame(clean, phantom)
    assert np.median(image[regions["shadow"]]) == 0.0


def test_rod_echo_reverberates_at_twice_its_depth(sim, phantom):
    image, regions = _rod_frame(sim, phantom)
    columns = np.flatnonzero(regions["surface"].any(axis=0))
    entry = np.argmax(regions["surface"][:, columns], axis=0) + int(round(1e-3 / GEOMETRY.spacing_v))
    middle = columns[len(columns) // 2]
    top = entry[len(columns) // 2]
    profile = image[:, middle - 3:middle + 4].mean(axis=1)
    ghost = profile[2 * top - 6:2 * top + 7].max()
    floor = np.median(profile[int(top * 1.4):int(top * 1.8)])
    assert ghost >= floor + 5.0 and ghost < profile[top - 3:top + 4].max() - 100.0
    quiet = BModeSimulator(phantom, GEOMETRY, replace(NOMINAL, reverberations=0)).render(
        upright_probe_pose(rod_x_at(phantom, 0.045) - 0.012, 0.045, SKIN, 0.0)).astype(float)
    assert quiet[2 * top - 6:2 * top + 7, middle - 3:middle + 4].mean(axis=1).max() < floor + 3.0


def test_side_lobes_leak_a_bright_echo_onto_neighbouring_beams(sim, phantom):
    # The container bottom (≥ 200 grey) ends at the edges of the rod's shadow: the shadowed
    # beams next to an edge pick up the bottom's echo through their side lobes.
    image, regions = _rod_frame(sim, phantom)
    plain = BModeSimulator(phantom, GEOMETRY, replace(NOMINAL, side_lobe=-200.0))
    reference, _ = _rod_frame(plain, phantom)
    bottom = slice(int(round(row(0.060))) - 1, int(round(row(0.060))) + 3)
    assert image[bottom].max(axis=0).mean() > 150
    shadowed = np.flatnonzero(regions["shadow"][bottom].all(axis=0))
    reach = int(round(NOMINAL.side_lobe_width / S))
    edges = np.r_[shadowed[:reach // 2], shadowed[-reach // 2:]]
    inside = shadowed[2 * reach:-2 * reach]
    assert inside.size > 10
    gained = image[bottom] - reference[bottom]
    assert gained[:, edges].mean() > 3.0
    assert abs(gained[:, inside].mean()) < 0.5


def test_gain_offset_shifts_grey_by_its_decibels(phantom):
    pose = upright_probe_pose(0.024, 0.0, SKIN, np.pi / 2)  # the cube: mid-grey, nothing clipped
    cube = (slice(int(row(0.031)), int(row(0.058))), slice(column(0.010), column(0.018)))
    nominal = BModeSimulator(phantom, GEOMETRY, NOMINAL)
    assert nominal.gain_offset == 0.0 and nominal.tgc_slope_error == 0.0
    base = nominal.render(pose)[cube].astype(float).mean()
    offsets = []
    for seed in range(4):
        jittered = BModeSimulator(phantom, GEOMETRY, replace(NOMINAL, gain_jitter=3.0, gain_seed=seed))
        assert abs(jittered.gain_offset) <= 3.0
        shift = jittered.render(pose)[cube].astype(float).mean() - base
        assert abs(shift - GREY_PER_DB * jittered.gain_offset) < 0.5
        offsets.append(jittered.gain_offset)
    assert np.ptp(offsets) > 1.0  # sessions differ
    # The default configuration draws the offset and a TGC slope error for this phantom.
    default = BModeSimulator(phantom, GEOMETRY, RendererConfig())
    assert 0.0 < abs(default.gain_offset) <= RendererConfig().gain_jitter
    assert abs(default.tgc_slope_error) <= RendererConfig().tgc_jitter


def test_noise_changes_between_poses_but_not_for_the_same_pose(sim, phantom):
    pose = upright_probe_pose(rod_x_at(phantom, 0.045) - 0.012, 0.045, SKIN, 0.0)
    moved = pose.copy()
    moved[:3, 3] += 1e-6 * pose[:3, 1]  # 1 µm: the same tissue, another frame
    _, regions = _rod_frame(sim, phantom)
    shadow = regions["shadow"]
    first, again, other = sim.render(pose), sim.render(pose), sim.render(moved)
    assert np.array_equal(first, again)
    assert np.mean(first[shadow] != other[shadow]) > 0.3
