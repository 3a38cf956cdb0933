# Obstacles at two depths (issue 18's evaluation phantom): in the thesis container, a shallow
# bone bar and a deep bone plate, each over an inclusion. The bar (7 mm, 8..15 mm deep) shades a
# vessel-like inclusion 25..37 mm deep that only views tilted across the bar reach; the plate
# (30 × 24 × 4 mm, 30..34 mm deep) lies over a second inclusion 40..52 mm deep, under clear
# tissue that an upright view sees: only steep tilts past the plate's edges see under it.
# Materials as config/phantom_ribs.yaml (agar, bone, an inclusion like the kidney's).
name: twodepth
surface_z: -0.10            # m, flat skin (top) surface of the phantom
bounds: {min: [-0.066, -0.066, -0.172], max: [0.066, 0.066, -0.10]}
medium: agar
above: air
speckle_seed: 23

materials:
  agar:      {speed_of_sound: 1540, density: 1020, attenuation: 0.5, backscatter: 0.01,
              specular: 0.5, diffuse: 0.2, echo_length: 3.0e-4}
  target:    {speed_of_sound: 1560, density: 1050, attenuation: 0.4, backscatter: 0.7,
              specular: 0.8, diffuse: 0.3, echo_length: 3.0e-4, state: inclusion}
  bone:      {speed_of_sound: 3500, density: 1900, attenuation: 20.0, backscatter: 0.05,
              specular: 1.0, diffuse: 0.4, echo_length: 1.0e-3, state: obstacle}
  acrylic:   {speed_of_sound: 2750, density: 1190, attenuation: 2.0, backscatter: 0.01,
              specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}
  air:       {speed_of_sound: 343, density: 1.2, attenuation: 50.0, backscatter: 0.0,
              specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}

shapes:
  - {name: container, type: box, center: [0, 0, -0.133], size: [0.126, 0.126, 0.066], material: acrylic}
  - {name: container_inside, type: box, center: [0, 0, -0.13], size: [0.12, 0.12, 0.06], material: agar}
  - {name: table_air, type: box, center: [0, 0, -0.169], size: [0.132, 0.132, 0.006], material: air}
  # Shallow: a vessel-like cylinder along y at x = −25 mm, 25..37 mm deep, under a bone bar.
  - {name: vessel, type: cylinder, start: [-0.025, -0.045, -0.131], end: [-0.025, 0.045, -0.131],
     radius: 0.006, material: target}
  - {name: bar, type: cylinder, start: [-0.025, -0.058, -0.1115], end: [-0.025, 0.058, -0.1115],
     radius: 0.0035, material: bone}
  # Deep: an ellipsoidal inclusion at x = +25 mm, 40..52 mm deep, under a bone plate 30..34 mm deep.
  - {name: deep_target, type: ellipsoid, center: [0.025, 0.0, -0.146], radii: [0.012, 0.016, 0.006],
     material: target}
  - {name: plate, type: box, center: [0.025, 0.0, -0.132], size: [0.030, 0.024, 0.004], material: bone}
