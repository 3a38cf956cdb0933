# The thesis phantom (§5.1.1) as shapes with acoustic materials, in the map frame (z up).
# A container whose inside is the 120×120×60 mm RoI around [0, 0, −0.13] m, filled with agar;
# an agar cube inclusion (strong backscatter, low attenuation) and a potato (bright surface,
# attenuating inside) on its bottom; a wooden stick lying diagonally across the top of both,
# from one corner of the RoI to the opposite one (it casts the shadow the guidance must look
# under); a few air-hole defects. Later shapes override earlier ones.
#
# Material keys follow PLUS's simulated US device: speed_of_sound m/s, density kg/m³,
# attenuation dB/cm/MHz, backscatter 1/m (volume echo per metre of path), specular and diffuse:
# fractions of the interface-reflected intensity returned in the specular lobe / diffusely,
# echo_length m over which the echo of a surface entering the material falls by 10 dB (PLUS's
# surface reflection intensity decay, 10 dB / echo_length).
# state: the ground-truth voxel state (background, inclusion, obstacle).
name: thesis
surface_z: -0.10            # m, flat skin (top) surface of the phantom
bounds: {min: [-0.066, -0.066, -0.172], max: [0.066, 0.066, -0.10]}
medium: agar                # fills everything no shape covers (also beyond the container)
above: air                  # above the skin surface
speckle_seed: 11            # fixes the scatterer field: same tissue, same speckle, every run

materials:
  agar:      {speed_of_sound: 1540, density: 1020, attenuation: 0.5, backscatter: 0.01,
              specular: 0.5, diffuse: 0.2, echo_length: 3.0e-4}
  cube_agar: {speed_of_sound: 1560, density: 1050, attenuation: 0.3, backscatter: 0.8,
              specular: 0.8, diffuse: 0.3, echo_length: 3.0e-4, state: inclusion}
  potato:    {speed_of_sound: 1700, density: 1150, attenuation: 2.0, backscatter: 0.06,
              specular: 0.9, diffuse: 0.4, echo_length: 6.0e-4}
  # Wood: a strong, rough, fibrous surface (long ring-down) that stops the beam within mm.
  wood:      {speed_of_sound: 3400, density: 900, attenuation: 20.0, backscatter: 0.05,
              specular: 1.0, diffuse: 0.4, echo_length: 1.0e-3, state: obstacle}
  acrylic:   {speed_of_sound: 2750, density: 1190, attenuation: 2.0, backscatter: 0.01,
              specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}
  air:       {speed_of_sound: 343, density: 1.2, attenuation: 50.0, backscatter: 0.0,
              specular: 1.0, diffuse: 0.3, echo_length: 5.0e-4}
  # A handmade phantom's air hole: gas-laced agar, a mild impedance step (bright rim, weak
  # shadow) and no scatterers inside (dark spot).
  void:      {speed_of_sound: 1100, density: 800, attenuation: 1.0, backscatter: 0.0,
              specular: 0.8, diffuse: 0.4, echo_length: 2.0e-4}

shapes:
  - {name: container, type: box, center: [0, 0, -0.133], size: [0.126, 0.126, 0.066], material: acrylic}
  - {name: container_inside, type: box, center: [0, 0, -0.13], size: [0.12, 0.12, 0.06], material: agar}
  - {name: table_air, type: box, center: [0, 0, -0.169], size: [0.132, 0.132, 0.006], material: air}
  # Cube on the container bottom: x 8..40 mm, y 6..38 mm, z −160..−128 mm (top 28 mm deep).
  - {name: cube, type: box, center: [0.024, 0.022, -0.144], size: [0.032, 0.032, 0.032], material: cube_agar}
  # Potato: a lumpy ellipsoid (union of two) on the bottom, top 30 mm deep.
  - name: potato
    type: union
    material: potato
    members:
      - {type: ellipsoid, center: [-0.026, -0.024, -0.145], radii: [0.026, 0.018, 0.015], rpy: [0, 0, 0.6]}
      - {type: ellipsoid, center: [-0.012, -0.036, -0.148], radii: [0.013, 0.011, 0.012]}
  # Wooden stick resting on the cube top, corner to corner across both objects.
  - {name: rod, type: cylinder, start: [-0.056, -0.050, -0.1245], end: [0.054, 0.056, -0.1245],
     radius: 0.0035, material: wood}
  # Air-hole defects (one inside the cube).
  - {name: hole1, type: sphere, center: [-0.035, 0.030, -0.118], radius: 0.0012, material: void}
  - {name: hole2, type: sphere, center: [0.030, -0.035, -0.138], radius: 0.0015, material: void}
  - {name: hole3, type: sphere, center: [0.002, 0.042, -0.127], radius: 0.0010, material: void}
  - {name: hole4, type: sphere, center: [-0.045, -0.005, -0.150], radius: 0.0013, material: void}
  - {name: hole5, type: sphere, center: [0.030, 0.015, -0.150], radius: 0.0010, material: void}
  - {name: hole6, type: sphere, center: [0.046, -0.012, -0.108], radius: 0.0011, material: void}
  - {name: hole7, type: sphere, center: [-0.010, 0.010, -0.112], radius: 0.0009, material: void}
