# Test phantom for the short evaluation (test/integration/test_evaluation_short.py): a bone
# plate too wide for any admissible beam to pass under it. The thesis phantom's container, agar
# and RoI; an 80 × 80 × 10 mm plate 10–20 mm below the skin, centred over the 100 mm probe
# workspace, and an inclusion sphere under it. Tilted 60° from the workspace edge a beam meets
# the plate before it is deep enough to pass under it, so the tissue under the plate's middle
# is unreachable even at 5 mm: the check "every known voxel is reachable" can fail here, where
# on the built-in phantoms only obstacle interiors are unreachable.
# Material keys and units as in config/phantom_thesis.yaml.
name: slab
surface_z: -0.10            # m, flat skin (top) surface
bounds: {min: [-0.066, -0.066, -0.172], max: [0.066, 0.066, -0.10]}
medium: agar
above: air
speckle_seed: 31

materials:
  agar:    {speed_of_sound: 1540, density: 1020, attenuation: 0.5, backscatter: 0.01,
            specular: 0.5, diffuse: 0.2, echo_length: 3.0e-4}
  organ:   {speed_of_sound: 1560, density: 1050, attenuation: 0.4, backscatter: 0.7,
            specular: 0.8, diffuse: 0.3, echo_length: 3.0e-4, state: inclusion}
  bone:    {speed_of_sound: 3500, density: 1900, attenuation: 20.0, backscatter: 0.05,
            specular: 1.0, diffuse: 0.4, echo_length: 1.0e-3, state: obstacle}
  acrylic: {speed_of_sound: 2750, density: 1190, attenuation: 2.0, backscatter: 0.01,
            specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}
  air:     {speed_of_sound: 343, density: 1.2, attenuation: 50.0, backscatter: 0.0,
            specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}

shapes:
  - {name: container, type: box, center: [0, 0, -0.133], size: [0.126, 0.126, 0.066], material: acrylic}
  - {name: container_inside, type: box, center: [0, 0, -0.13], size: [0.12, 0.12, 0.06], material: agar}
  - {name: table_air, type: box, center: [0, 0, -0.169], size: [0.132, 0.132, 0.006], material: air}
  - {name: organ, type: ellipsoid, center: [0, 0, -0.14], radii: [0.02, 0.015, 0.012], material: organ}
  - {name: plate, type: box, center: [0, 0, -0.115], size: [0.08, 0.08, 0.01], material: bone}
