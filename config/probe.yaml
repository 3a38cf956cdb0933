# Probe, tracker mount and B-mode image geometry, loaded into the `probe` namespace by guide.launch
# and read by every node (SI units: metres, radians).
frames:
  map: map                  # fixed world frame of the tracker (REP-105 style)
  camera: camera_link       # tracked RGB-D + IMU camera
  probe: probe              # transducer face centre: x along the array, z up the handle
  image: us_image           # top centre of the B-mode image: x along columns, y along rows
# camera_link → probe, fixed by the 3D-printed mount (thesis eq. 4.1 and §5.1.3).
camera_to_probe:
  translation: [-0.0398, -0.0175, -0.1065]  # m, in camera_link
  rpy: [0.0, 0.0, -1.5707963267948966]      # rad, Rz(-90°)
image:
  rows: 459
  columns: 394
  spacing_u: 0.00015        # m per column (see docs/simulation.md for the choice)
  spacing_v: 0.00015        # m per row: 459 rows span 68.7 mm, deeper than the 60 mm region
  kind: linear              # linear | curvilinear
  radius: 0.0               # m, curvilinear only: virtual apex above the face
  fan_angle: 0.0            # rad, curvilinear only
  data_region: []           # [x, y, width, height] pixels with image data (a PLUS clip rectangle); []: all
