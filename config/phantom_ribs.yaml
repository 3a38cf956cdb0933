# Rib-like bars over a kidney-like organ: the intercostal view of abdominal ultrasound.
# The same acrylic container and agar as the thesis phantom (its inside is the 120×120×60 mm
# RoI around [0, 0, −0.13] m), so the default guide configuration applies. Four parallel bone
# bars along x, 10 mm thick, 24 mm apart (14 mm gaps), 12 mm below the skin, shade bands of a
# bean-shaped inclusion lying 20–45 mm deep: an upright probe sees the organ only through the
# gaps; the strips under the bars need views tilted along y through a gap.
# Material keys and units as in config/phantom_thesis.yaml.
name: ribs
surface_z: -0.10            # m, flat skin (top) surface
bounds: {min: [-0.066, -0.066, -0.172], max: [0.066, 0.066, -0.10]}
medium: agar
above: air
speckle_seed: 23

materials:
  agar:    {speed_of_sound: 1540, density: 1020, attenuation: 0.5, backscatter: 0.01,
            specular: 0.5, diffuse: 0.2, echo_length: 3.0e-4}
  # Renal parenchyma: brighter and a little faster than the agar, low attenuation (the image
  # analysis finds it as an inclusion like the thesis's agar cube).
  kidney:  {speed_of_sound: 1560, density: 1050, attenuation: 0.4, backscatter: 0.7,
            specular: 0.8, diffuse: 0.3, echo_length: 3.0e-4, state: inclusion}
  # Cortical bone: a bright, rough surface and a complete shadow behind it.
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
  # Kidney: a bean from two overlapping ellipsoids, long axis 30° off x, 20..45 mm deep.
  - name: kidney
    type: union
    material: kidney
    members:
      - {type: ellipsoid, center: [-0.012, -0.006, -0.1325], radii: [0.030, 0.017, 0.0125], rpy: [0, 0, 0.52]}
      - {type: ellipsoid, center: [0.016, 0.012, -0.1325], radii: [0.020, 0.015, 0.0115], rpy: [0, 0, 0.75]}
  # Ribs: bars along x at y = −36, −12, 12, 36 mm, centres 12 mm below the skin (top 7 mm deep).
  - {name: rib1, type: cylinder, start: [-0.058, -0.036, -0.112], end: [0.058, -0.036, -0.112],
     radius: 0.005, material: bone}
  - {name: rib2, type: cylinder, start: [-0.058, -0.012, -0.112], end: [0.058, -0.012, -0.112],
     radius: 0.005, material: bone}
  - {name: rib3, type: cylinder, start: [-0.058, 0.012, -0.112], end: [0.058, 0.012, -0.112],
     radius: 0.005, material: bone}
  - {name: rib4, type: cylinder, start: [-0.058, 0.036, -0.112], end: [0.058, 0.036, -0.112],
     radius: 0.005, material: bone}
