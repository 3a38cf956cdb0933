# calculation_node parameters (SI units: metres, radians, seconds).
roi:                         # region of interest, an axis-aligned box in map (thesis §5.1.3)
  center: [0.0, 0.0, -0.13]
  size: [0.12, 0.12, 0.06]
  voxel_size: 0.002          # overridden by guide.launch voxel_size:=...
  priority_boxes: []         # [[xmin, ymin, zmin, xmax, ymax, zmax], ...] score higher
analysis:                    # B-mode classification (thesis §4.2, §5.1.5; docs/image_analysis.md)
  # Levels are fractions of the way from the frame's own noise floor (0) to its tissue or bright
  # level (1), contrasts multiples of its tissue level: no absolute grey level, any scanner's gain.
  analysis_spacing: 0.00015  # m, frames are averaged down to about this pixel size first
  signal_window: 0.00135     # m, box of the local mean
  signal_level: 0.22         # of the way from floor to tissue level; below: no signal (weak, or unknown below the last echo)
  shadow_level: 0.25         # a shadow stays at most this dark (floor to tissue level) ...
  shadow_length: 0.004       # m ... for at least this long
  shadow_rest: 0.5           # and the rest of the column stays under this (a cyst's tissue below does not)
  shadow_echoes: 0.15        # but for this share of its rows (reverberation ghosts, side lobes)
  obstacle_level: 0.4        # a ridge this bright (floor to bright level) above a shadow is an obstacle
  obstacle_min_thickness: 0.0004
  obstacle_max_thickness: 0.006   # m, the bright echo may ring down this long before its shadow
  obstacle_max_depth: 0.08
  obstacle_min_width: 0.0006      # m, narrower ridges are speckle
  inclusion_contrast: 2.4    # window maximum above 2.4 × the tissue level (thesis: 60 over ≈ 25)
  inclusion_window: 0.00075  # m
  inclusion_mean_contrast: 1.8    # and the local mean above 1.8 × tissue level (0: the thesis rule alone)
  inclusion_mean_window: 0.00225  # m
  inclusion_min_thickness: 0.004  # m along the beam: a thinner bright layer is an interface (floor, wall)
  grazing_angle: 1.0472
  near_field: 0.006          # m under the skin: tissue in view there, no shadow yet (tissue level)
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
  linear_reach: 0.05         # m a linear sweep may run each way, one voxel per step (at least sweep_steps steps)
  fan_step: 0.08726646259971647   # 5°
  max_tilt: 1.0471975511965976    # 60°
  min_gain: 10.0
  initial_overlap: 0.1
  tilted: true               # candidates tilted about the contact line too, by fan steps up to max_tilt (docs/planner.md)
  tilt_coarsest: 0.01        # m, coarsest pooled map of the tilted search
  tilt_keep: [1024, 384]     # tilted candidates kept after the coarsest grid and the next
  priority_margin: 0.003     # m: unknown voxels this near a found inclusion are priority (with those under obstacles)
  coupling_gap: 0.001        # m: on a curved skin estimate the predicted image leaves out elements further above it
session:
  target_coverage: 1.0       # known share of the achievable voxels that ends guidance (1.0: until no sweep
                             # reveals planner/min_gain voxels or min_gain_rate ends it; the thesis: 0.96 of the RoI)
  min_gain_rate: 0.00016666666666666666  # 1/s (1 %/min): end guidance when the best path adds less of the RoI per
                             # second of operator time (chosen from the evaluation, docs/evaluation.md; 0: never)
  achievable_cell: 0.004     # m, block length of the estimate of what is still achievable (status remaining_coverage)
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
operator_time:               # the operator guidance plans for: a path's expected duration (docs/planner.md)
  speed: 0.008               # m/s along a path (the product's simulated operator)
  angular_speed: 0.35        # rad/s, fans and rotations
  transit_speed: 0.016       # m/s from one path to the next
  reaction_time: 0.5         # s from a new suggestion to the first movement
speed:                       # scanning-speed feedback on /guide/status and in RViz
  hold: 1.0                  # s a "too fast" warning stays after the last pair of image planes a voxel apart
  max_interval: 0.5          # s; frames further apart in time are a pause, not a fast sweep
skin:                        # the skin estimate: contact points of in-contact images (+ a depth camera's), docs/planner.md
  estimate: false            # true: the planner places candidates on it (curved bodies); false: flat at the RoI's top
  depth_camera: false        # also fuse sensor_msgs/PointCloud2 skin points from /guide/skin_surface (map frame)
  spacing: 0.002             # m between the height map's nodes
  margin: 0.01               # m the height map reaches beyond the RoI's footprint
  min_points: 6              # skin points within a node's 3 × 3 cells for its plane fit
  cloud_weight: 1.0          # weight of a depth-camera point against a contact point
  contact_min_mean: 1.0      # grey: a darker image column does not touch the skin

node:
  tf_timeout: 0.3            # s an image waits for its pose (after it came and after its stamp) before it is dropped
  max_tf_gap: 0.5            # s: no pose is interpolated across a longer tracking outage (tf_gap)
  max_future: 0.5            # s an image or a transform may be stamped ahead of the clock (future_stamp)
  queue_size: 2000           # images waiting for registration; beyond this the oldest are dropped
  queue_bytes: 268435456     # bytes of images waiting, at most (256 MiB)
  max_pose_distance: 0.1     # m; a probe farther than this from the region is rejected
  status_rate: 2.0           # Hz
  marker_rate: 2.0           # Hz, at most 5
  blurred_queries: 5000      # blurred voxels sent to the scan-plane estimator (evenly sampled beyond)
  estimator_timeout: 2.0     # s to wait for the estimate_scan_plane service
  map_dir: ""                # voxel map snapshot after each path ("": results_dir/maps when results_dir is set)
  session_dir: ""            # state and recording of this session (guide.launch: a new folder under sessions:=)
  resume: ""                 # session folder to continue (guide.launch resume:=<folder>; ""/false: fresh)
  save_period: 5.0           # s between saves of the session state (and after every path)
  time_offset: 0.0           # s: the pose is looked up at image stamp + time_offset (image latency: negative)
  roi_auto: false            # guide.launch roi:=auto: the region of interest is the box around the first frames
  roi_auto_frames: 300       # frames that decide it (or fewer when no image came for roi_auto_idle)
  roi_auto_idle: 1.0         # s without an image that ends the collection (a recording played to its end)
  roi_auto_margin: 0.01      # m added around the sweep on every side
  map_period: 2.0            # s between guide/voxel_map clouds (igtl_bridge's labelmap), only while subscribed; 0: never
