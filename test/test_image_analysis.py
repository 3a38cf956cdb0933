import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry
from freehand_us_guide.image_analysis import AnalysisConfig, ImageAnalyzer

GEOMETRY = ImageGeometry()


def speckle(seed=0, mean=20.0):
    rng = np.random.default_rng(seed)
    return np.clip(rng.rayleigh(mean / 1.2533, size=(GEOMETRY.rows, GEOMETRY.columns)), 0, 255).astype(np.uint8)


def test_bright_run_over_dark_is_obstacle_and_below_is_shadow():
    image = speckle()
    image[100:106, 150:250] = 230          # 0.9 mm bright rod surface
    image[106:, 150:250] = 2               # its shadow
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    obstacle = labels.states == voxel_state.OBSTACLE
    # On the reflector, from its crest down to the shadow; nothing in the tissue above it.
    assert obstacle[100:109, 160:240].any(axis=0).all()
    assert not obstacle[:100].any() and not obstacle[109:].any()
    assert labels.shadow[109:, 160:240].all()
    assert (labels.states[109:, 160:240] == voxel_state.UNKNOWN).all()
    # Beside the rod the same depths are evidence.
    assert (labels.states[200:, :100] != voxel_state.UNKNOWN).all()
    assert not labels.shadow[:, :140].any()


def test_bright_layer_over_bright_tissue_is_not_an_obstacle():
    image = speckle()
    image[100:106, 150:250] = 230
    image[106:200, 150:250] = 120          # a reflective inclusion, no shadow
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    assert not (labels.states == voxel_state.OBSTACLE).any()
    assert (labels.states[110:190, 160:240] == voxel_state.INCLUSION).all()


THESIS_RULE = AnalysisConfig(inclusion_mean_contrast=0.0, inclusion_min_thickness=0.0)


def test_inclusion_by_5x5_max_above_the_tissue_level():
    thesis_rule = ImageAnalyzer(GEOMETRY, THESIS_RULE)
    image = np.full((GEOMETRY.rows, GEOMETRY.columns), 20, np.uint8)
    image[200, 200] = 49                   # above 2.4 × the tissue level 20 (the thesis's 60 over 25)
    inclusion = thesis_rule.analyze(image).states == voxel_state.INCLUSION
    assert inclusion.sum() == 25 and inclusion[198:203, 198:203].all()
    image[200, 200] = 48                   # not above the threshold
    assert not (thesis_rule.analyze(image).states == voxel_state.INCLUSION).any()


def test_bright_speckle_grains_are_not_inclusion_but_reflective_tissue_is():
    image = speckle(seed=2)
    grains = np.random.default_rng(5).integers(0, image.size, 400)
    image.reshape(-1)[grains] = 90         # isolated bright grains in dark tissue
    image[250:350, 100:200] = np.clip(speckle(seed=3, mean=110)[250:350, 100:200], 0, 255)
    states = ImageAnalyzer(GEOMETRY).analyze(image).states
    inclusion = states == voxel_state.INCLUSION
    assert inclusion[258:342, 108:192].mean() > 0.99
    outside = np.ones_like(inclusion)
    outside[240:360, 90:210] = False
    assert inclusion[outside].mean() < 0.002
    thesis_rule = ImageAnalyzer(GEOMETRY, THESIS_RULE).analyze(image).states
    assert (thesis_rule == voxel_state.INCLUSION)[outside].mean() > 0.05


def test_a_dark_pocket_with_signal_below_is_weak_but_known_and_not_blurred():
    image = speckle()
    image[300:360, :] = 2                  # a dark band the beams cross: tissue below returns echoes
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    assert labels.weak[310:350, 20:-20].all()
    assert (labels.states[310:350, 20:-20] == voxel_state.BACKGROUND).all()
    assert labels.weak[:290].mean() < 0.01 and labels.weak[370:].mean() < 0.01
    assert not labels.shadow.any()
    assert not labels.blurred[300:360].any()  # no boundary to re-aim at


def test_signal_lost_to_the_bottom_of_the_image_is_unobserved():
    image = speckle()
    image[300:, :] = 2                     # no echo ever comes back below row 300
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    assert labels.shadow[310:].all() and (labels.states[310:] == voxel_state.UNKNOWN).all()
    assert not labels.weak[310:].any()
    assert not labels.shadow[:290].any()


def test_a_dim_reflector_with_a_shadow_is_an_obstacle_relative_to_the_frame():
    image = speckle()
    image[100:104, 150:250] = 90           # a reflector whose specular echo went elsewhere: dim
    image[104:, 150:250] = 1               # but nothing passes it
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    # 90 is no bright grey, but 4.5 × this frame's tissue level, with a shadow beneath.
    assert (labels.states[98:106, 160:240] == voxel_state.OBSTACLE).any(axis=0).all()
    assert (labels.states[110:, 160:240] == voxel_state.UNKNOWN).all()
    assert not labels.weak[:, 160:240].any()
    assert (labels.states[110:, :140] != voxel_state.UNKNOWN).all()


def test_grazing_boundary_is_blurred_normal_boundary_is_not():
    image = speckle()
    image[150:300, 100:300] = 120          # a box: top/bottom edges face the beam, sides are grazing
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    sides = labels.blurred[170:280, 90:110]
    top = labels.blurred[140:160, 130:270]
    assert sides.any(axis=1).mean() > 0.9
    assert top.mean() < 0.02
    assert not (labels.blurred & labels.weak).any()


def test_contact_check():
    analyzer = ImageAnalyzer(GEOMETRY)
    assert not analyzer.has_contact(np.zeros((GEOMETRY.rows, GEOMETRY.columns), np.uint8))
    assert analyzer.has_contact(speckle())


def test_parameters_are_validated_with_names():
    with pytest.raises(ValueError, match="inclusion_contrast"):
        ImageAnalyzer(GEOMETRY, AnalysisConfig(inclusion_contrast=300))


def test_an_echo_that_rings_down_before_its_shadow_is_one_obstacle():
    image = speckle()
    ring = np.linspace(230, 20, 28).astype(np.uint8)      # 4.2 mm of ring-down, as a wooden rod gives
    image[140:168, 150:250] = ring[:, None]
    image[168:, 150:250] = 0
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    obstacle = labels.states == voxel_state.OBSTACLE
    assert obstacle[146:160, 155:245].all()               # from the crest through most of its ring-down
    assert not obstacle[:140].any()
    assert labels.shadow[170:, 155:245].all() and not labels.shadow[:140].any()
    assert not obstacle[:, :145].any() and not obstacle[:, 255:].any()


def test_a_dark_run_too_far_below_the_echo_is_no_obstacle_but_unobserved():
    image = speckle()
    image[100:106, 150:250] = 230
    image[106:170, 150:250] = 60                          # 9.6 mm of tissue, then dark
    image[170:, 150:250] = 0
    labels = ImageAnalyzer(GEOMETRY).analyze(image)
    # The 230 echo is no obstacle: its crest lies more than obstacle_max_thickness above the shadow.
    assert not (labels.states[:130] == voxel_state.OBSTACLE).any()
    # No signal comes back from below: unobserved all the same.
    assert not labels.shadow[:165].any() and labels.shadow[175:, 160:240].all()
    assert (labels.states[110:165, 160:240] != voxel_state.UNKNOWN).all()


def test_obstacle_thickness_limits_are_validated():
    with pytest.raises(ValueError, match="obstacle_max_thickness"):
        AnalysisConfig(obstacle_max_thickness=1e-4).validate()


def test_pixels_outside_the_data_region_or_the_given_region_are_unknown():
    cut = ImageGeometry(data_region=(50, 0, 200, GEOMETRY.rows))
    states = ImageAnalyzer(cut).analyze(speckle()).states
    assert (states[:, :50] == voxel_state.UNKNOWN).all() and (states[:, 250:] == voxel_state.UNKNOWN).all()
    assert (states[:, 60:240] != voxel_state.UNKNOWN).mean() > 0.95
    region = np.zeros((GEOMETRY.rows, GEOMETRY.columns), dtype=bool)
    region[100:300, :] = True
    states = ImageAnalyzer(GEOMETRY, region=region).analyze(speckle()).states
    assert (states[~region] == voxel_state.UNKNOWN).all() and (states[region] != voxel_state.UNKNOWN).mean() > 0.95
