# Simulation parameters for the closed-loop evaluation (rosrun freehand_us_guide evaluate):
# config/simulation.yaml with a faster operator, so that a full session takes minutes, not a
# quarter of an hour. Along paths the hand moves at the sonographers' median pace (16 mm/s,
# twice the 8 mm/s of the product's simulation; at 20 frames/s image planes are 0.8 mm apart
# by the hand's motion, but with the tracker's jitter the gaps reach the 1 mm voxel and leave
# stripes unknown: docs/evaluation.md, "Issue 18 at the product's operator speed"), between
# paths at 30 mm/s; fans keep 0.35 rad/s (at 60 mm depth consecutive frames stay about 1 mm
# apart). Everything else equals config/simulation.yaml.

publish_rate: 20.0             # Hz, simulated image stream of simulation_node

renderer:                      # freehand_us_guide.simulation.RendererConfig
  frequency: 5.0e+6            # Hz, centre frequency (attenuation scales with it)
  scan_lines: 128              # beams per frame (as PLUS's simulator), interpolated to the columns
  voxel_size: 2.5e-4           # m, precomputed region grid
  tgc_attenuation: 0.5         # dB/cm/MHz compensated by time-gain control (the agar's)
  gain: 61.5                   # dB before log compression: agar speckle (with the noise) ≈ 25 grey
  dynamic_range: 60.0          # dB shown as grey 0..255
  resolution_cell: 3.0e-4      # m, axial scatterer length summed into one echo sample
  specular_exponent: 16.0      # specular lobe cos^n(incidence angle)
  coupling_gap: 1.0e-3         # m, elements further above the skin receive nothing
  image_speed_of_sound: 1540.0 # m/s the scanner assumes to turn echo time into depth
  speckle_cell: 2.0e-4         # m, scatterer field cell (fixed in the map frame)
  speckle_lateral: 4.0e-4      # m, scatterer correlation length along map x, y
  speckle_axial: 2.0e-4        # m, along map z
  # Realism, measured on a real recording (docs/simulation.md, "Realism against real frames").
  noise_floor: -1.0            # dB above grey 0 (nominal gain) of the receiver noise after the TGC: the real
                               # frames' shadow-to-tissue ratio at the thesis's agar grey (docs/simulation.md)
  thermal_noise_depth: 0.075   # m, depth where the TGC-amplified thermal noise reaches noise_floor
  noise_averaging: 32          # noise looks averaged per sample (persistence, filtering): spread of the floor
  face_reflection: -40.0       # dB, intensity the probe face reflects back: reverberation ghosts
  reverberations: 2            # ghosts of each surface echo, at 2×, 3× its depth
  side_lobe: -35.0             # dB, intensity a beam receives from its neighbours (total)
  side_lobe_width: 2.0e-3      # m, half-width across the array the side lobes reach
  gain_jitter: 3.0             # dB, the session's gain offset is uniform in ±gain_jitter
  tgc_jitter: 0.25             # dB/cm, the session's TGC slope error is uniform in ±tgc_jitter
  gain_seed: 0                 # with the phantom's speckle_seed, draws the offset and the slope error

operator:                      # freehand_us_guide.simulation.OperatorConfig
  speed: 0.016                 # m/s along a path: sonographers' median pace
  angular_speed: 0.35          # rad/s for fan sweeps
  transit_speed: 0.030         # m/s between paths
  transit_mode: contact        # contact (slide, still imaging) or lifted
  lifted_height: 0.02          # m raised in a lifted transit
  reaction_lag: 0.5            # s from a new suggestion to the first movement
  hand_noise_position: 5.0e-4  # m std, hand wander along the skin
  hand_noise_press: 2.0e-4     # m std, pressing depth (into the skin only)
  hand_noise_angle: 0.0175     # rad std, hand wobble (≈ 1°)
  hand_noise_time: 0.5         # s, correlation time of the hand's wander
  tracker_noise_position: 3.0e-4  # m std, tracker jitter
  tracker_noise_angle: 0.005      # rad std
  tracker_drift_position: 2.0e-4  # m/√s, random-walk drift (depth / IMU error accumulates)
  tracker_drift_angle: 1.0e-3     # rad/√s
  contact_tolerance: 1.0e-3    # m, lifted less than this counts as in contact
