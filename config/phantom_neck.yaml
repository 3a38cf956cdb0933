# A neck-like body: the skin is the top of an ellipsoid (radii 80 mm across, 200 mm along the
# neck, 50 mm up; top at z = −0.10 m over x = y = 0, 11 mm lower and 27° steep at x = ±50 mm,
# 13 mm and 28° at the workspace's corners), over a trachea-like cartilage ring (an obstacle in the middle), thyroid-like lobes either side
# of it (inclusions) and two carotid-like vessels (anechoic, background) outside them. It fits
# the default RoI and workspace of config/guide.yaml (120 × 120 × 60 mm around [0, 0, −0.13] m,
# a 100 mm square).
# Material keys and units as in config/phantom_thesis.yaml.
name: neck
skin: {type: ellipsoid, center: [0.0, 0.0, -0.15], radii: [0.08, 0.2, 0.05], spacing: 5.0e-4}
bounds: {min: [-0.066, -0.066, -0.172], max: [0.066, 0.066, -0.10]}
medium: tissue
above: air
speckle_seed: 37

materials:
  tissue:    {speed_of_sound: 1540, density: 1020, attenuation: 0.5, backscatter: 0.01,
              specular: 0.5, diffuse: 0.2, echo_length: 3.0e-4}
  thyroid:   {speed_of_sound: 1560, density: 1050, attenuation: 0.4, backscatter: 0.7,
              specular: 0.8, diffuse: 0.3, echo_length: 3.0e-4, state: inclusion}
  cartilage: {speed_of_sound: 3200, density: 1700, attenuation: 15.0, backscatter: 0.05,
              specular: 1.0, diffuse: 0.4, echo_length: 1.0e-3, state: obstacle}
  blood:     {speed_of_sound: 1570, density: 1060, attenuation: 0.2, backscatter: 0.0,
              specular: 0.6, diffuse: 0.3, echo_length: 3.0e-4}
  air:       {speed_of_sound: 343, density: 1.2, attenuation: 50.0, backscatter: 0.0,
              specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}

shapes:
  # Trachea: a cartilage tube along y, 8 mm under the skin; air inside it.
  - {name: trachea, type: cylinder, start: [0.0, -0.07, -0.122], end: [0.0, 0.07, -0.122],
     radius: 0.011, material: cartilage}
  - {name: trachea_lumen, type: cylinder, start: [0.0, -0.07, -0.122], end: [0.0, 0.07, -0.122],
     radius: 0.008, material: air}
  # Thyroid lobes either side of the trachea.
  - {name: lobe_left, type: ellipsoid, center: [-0.022, 0.0, -0.124], radii: [0.008, 0.022, 0.009],
     material: thyroid}
  - {name: lobe_right, type: ellipsoid, center: [0.022, 0.005, -0.125], radii: [0.008, 0.020, 0.009],
     material: thyroid}
  # Carotid arteries, 12–16 mm deep.
  - {name: carotid_left, type: cylinder, start: [-0.038, -0.07, -0.132], end: [-0.038, 0.07, -0.132],
     radius: 0.004, material: blood}
  - {name: carotid_right, type: cylinder, start: [0.038, -0.07, -0.132], end: [0.038, 0.07, -0.132],
     radius: 0.004, material: blood}
