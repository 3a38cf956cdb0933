# calculation_node parameters (SI units: metres, radians, seconds).
roi:                         # region of interest, an axis-aligned box in map (thesis §5.1.3)
  center: [0.0, 0.0, -0.13]
  size: [0.12, 0.12, 0.06]
  voxel_size: 0.002          # overridden by guide.launch voxel_size:=...
  priority_boxes: []         # [[xmin, ymin, zmin, xmax, ymax, zmax], ...] score higher
analysis:                    # B-mode classification (thesis §4.2, §5.1.5; docs/image_analysis.md)
  inclusion_threshold: 60
  inclusion_window: 5
  inclusion_mean: 45.0       # and the 15×15 mean above this (0: the thesis rule alone)
  inclusion_mean_window: 15
  obstacle_intensity: 150
  obstacle_min_thickness: 0.0004
  obstacle_max_thickness: 0.008   # m, the bright echo may ring down this long before its shadow
  obstacle_max_depth: 0.05
  shadow_intensity: 12.0
  shadow_length: 0.005
  weak_signal: 6.0          # 9×9 mean below this is no signal: weak, or unknown below the last echo
  weak_signal_window: 9
  grazing_angle: 1.0472
  contact_min_mean: 1.0
planner:                     # next-best-scan search (thesis §4.3, §5.1.3)
  workspace_center: [0.0, 0.0]
  workspace_size: 0.1
  yaw_step: 0.10471975511965977   # 6°
  layers: [4, 2, 1]
  keep: [256, 128]
  unknown_score: 1.0
  priority_score: 2.0
  obstacle_score: -100.0
  continuity_weight: 200.0
  sweep_steps: 15
  fan_step: 0.08726646259971647   # 5°
  max_tilt: 1.0471975511965976    # 60°
  min_gain: 10.0
  initial_overlap: 0.1
session:
  coverage_threshold: 1.0   # 1.0: guide until no sweep reveals planner/min_gain voxels (thesis: 0.96)
  strategy: guided           # guided | single_resolution | raster | random | initial_only (baselines)
  seed: 0                    # random baseline only
  max_paths: 40
  auto_complete: true
  max_refine_paths: 3
  refine_tilt: 0.17453292519943295  # 10°
  refine_max_angle: 0.6981317007977318  # 40°: REFINE views at most this far off the normal
  max_attempts: 2            # paths predicting a voxel visible before it stops attracting the planner
  completion:
    position_tolerance: 0.008
    angle_tolerance: 0.14     # rad (8°)
    required_fraction: 0.8
node:
  tf_timeout: 0.3            # s to wait for the pose at an image's stamp before dropping it
  queue_size: 2000           # images waiting for registration; beyond this the oldest are dropped
  max_pose_distance: 0.1     # m; a probe farther than this from the region is rejected
  status_rate: 2.0           # Hz
  marker_rate: 2.0           # Hz, at most 5
  blurred_queries: 5000      # blurred voxels sent to the scan-plane estimator (evenly sampled beyond)
  estimator_timeout: 2.0     # s to wait for the estimate_scan_plane service
  map_dir: ""                # voxel map snapshot after each path ("": results_dir/maps when results_dir is set)
  resume_map: ""             # start from a snapshot (.npz) instead of an empty map
