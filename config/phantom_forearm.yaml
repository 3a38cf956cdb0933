# A forearm-like body: a cylinder of radius 40 mm along map y whose top is the skin (z = −0.10 m
# on its axis line x = 0), soft tissue inside with two bones along the arm (radius- and ulna-like,
# 19 and 23 mm under the skin above them) and a bright inclusion between and below them. Beyond
# the arm's sides (|x| ≥ 40 mm) the skin stays at the axis height, z = −0.14 m.
# The skin is 30 mm lower at x = ±40 mm than on top and 38.7° steep at x = ±25 mm, so the guide
# needs planner/workspace_size 0.05 (config/guide_forearm.yaml); the RoI of config/guide.yaml
# (120 × 120 × 60 mm around [0, 0, −0.13] m) holds the body's top 60 mm.
# Material keys and units as in config/phantom_thesis.yaml.
name: forearm
skin: {type: cylinder, center: [0.0, 0.0, -0.14], axis: [0.0, 1.0, 0.0], radius: 0.04, spacing: 5.0e-4}
bounds: {min: [-0.066, -0.066, -0.172], max: [0.066, 0.066, -0.10]}
medium: tissue
above: air
speckle_seed: 31

materials:
  tissue:  {speed_of_sound: 1540, density: 1020, attenuation: 0.5, backscatter: 0.01,
            specular: 0.5, diffuse: 0.2, echo_length: 3.0e-4}
  # A tendon / ganglion-like bright inclusion (found by the image analysis like the thesis's cube).
  bright:  {speed_of_sound: 1560, density: 1050, attenuation: 0.4, backscatter: 0.7,
            specular: 0.8, diffuse: 0.3, echo_length: 3.0e-4, state: inclusion}
  # Cortical bone: a bright, rough surface and a complete shadow behind it.
  bone:    {speed_of_sound: 3500, density: 1900, attenuation: 20.0, backscatter: 0.05,
            specular: 1.0, diffuse: 0.4, echo_length: 1.0e-3, state: obstacle}
  air:     {speed_of_sound: 343, density: 1.2, attenuation: 50.0, backscatter: 0.0,
            specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}

shapes:
  - {name: radius_bone, type: cylinder, start: [0.012, -0.07, -0.128], end: [0.012, 0.07, -0.128],
     radius: 0.007, material: bone}
  - {name: ulna, type: cylinder, start: [-0.016, -0.07, -0.132], end: [-0.016, 0.07, -0.132],
     radius: 0.006, material: bone}
  - {name: inclusion, type: ellipsoid, center: [-0.002, 0.015, -0.147], radii: [0.008, 0.014, 0.006],
     material: bright}
