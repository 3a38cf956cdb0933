# An obstacle lying at an angle over an inclusion: a flat, strongly attenuating plate inclined
# 35° about the map x axis above an ellipsoidal inclusion. Its shadow under vertical beams covers
# most of the inclusion's top; views tilted along the plate's slope look past its lower edge,
# views from the other side are blocked for longer. Same container and agar as the thesis
# phantom, so the default guide configuration (RoI 120×120×60 mm around [0, 0, −0.13] m)
# applies. Material keys and units as in config/phantom_thesis.yaml.
name: oblique
surface_z: -0.10            # m, flat skin (top) surface
bounds: {min: [-0.066, -0.066, -0.172], max: [0.066, 0.066, -0.10]}
medium: agar
above: air
speckle_seed: 37

materials:
  agar:      {speed_of_sound: 1540, density: 1020, attenuation: 0.5, backscatter: 0.01,
              specular: 0.5, diffuse: 0.2, echo_length: 3.0e-4}
  lesion:    {speed_of_sound: 1560, density: 1050, attenuation: 0.3, backscatter: 0.8,
              specular: 0.8, diffuse: 0.3, echo_length: 3.0e-4, state: inclusion}
  # A calcified plate (like the wood of the thesis phantom): opaque within millimetres.
  plate:     {speed_of_sound: 3400, density: 1500, attenuation: 20.0, backscatter: 0.05,
              specular: 1.0, diffuse: 0.4, echo_length: 1.0e-3, state: obstacle}
  acrylic:   {speed_of_sound: 2750, density: 1190, attenuation: 2.0, backscatter: 0.01,
              specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}
  air:       {speed_of_sound: 343, density: 1.2, attenuation: 50.0, backscatter: 0.0,
              specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}

shapes:
  - {name: container, type: box, center: [0, 0, -0.133], size: [0.126, 0.126, 0.066], material: acrylic}
  - {name: container_inside, type: box, center: [0, 0, -0.13], size: [0.12, 0.12, 0.06], material: agar}
  - {name: table_air, type: box, center: [0, 0, -0.169], size: [0.132, 0.132, 0.006], material: air}
  # Inclusion: an ellipsoid 36×28×20 mm, top 28 mm deep, centre 38 mm deep.
  - {name: lesion, type: ellipsoid, center: [0.004, -0.002, -0.138], radii: [0.018, 0.014, 0.010],
     rpy: [0, 0, 0.3], material: lesion}
  # Plate 44 × 36 × 4 mm, rolled 35° about x: its edges lie about 6 mm and 30 mm deep.
  - {name: plate, type: box, center: [0.0, 0.0, -0.118], size: [0.044, 0.036, 0.004],
     rpy: [0.61, 0, 0], material: plate}
