# scan_plane_estimator_node parameters (SI units). They must agree with config/probe.yaml
# (image depth) and config/guide.yaml (planner workspace and max_tilt, skin at the RoI top).
k: 20                        # neighbours for the PCA normal (thesis eq. 4.5–4.7)
min_neighbours: 6            # fewer inside search_radius: "too few neighbours"
search_radius: 0.01          # m
skin_height: -0.10           # m, flat skin at the top of the region of interest
workspace_half_size: 0.05    # m, the planner's 100 mm square
workspace_centre_x: 0.0
workspace_centre_y: 0.0
image_depth: 0.0687          # m, the deepest row: (459 − 1) rows × 0.15 mm (ImageGeometry.depth)
max_tilt: 1.0471975511965976 # rad, 60°, as the planner's: largest angle between probe axis and skin normal
# Input limits (docs/scan_plane_estimator.md, "Bad input"):
max_queries: 10000           # voxels per estimate_scan_plane request; more: refused (guide.yaml sends ≤ node/blurred_queries, 5000)
max_cloud_points: 1000000    # points per inner or skin cloud; more: refused as too_large
cloud_queue_size: 10         # clouds waiting per topic while one is processed
