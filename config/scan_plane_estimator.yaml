# scan_plane_estimator_node parameters (SI units). They must agree with config/probe.yaml
# (image depth and half width) and config/guide.yaml (planner workspace, skin at the RoI top).
k: 20                        # neighbours for the PCA normal (thesis eq. 4.5–4.7)
min_neighbours: 6            # fewer inside search_radius: "too few neighbours"
search_radius: 0.01          # m
skin_height: -0.10           # m, flat skin at the top of the region of interest
workspace_half_size: 0.05    # m, the planner's 100 mm square
workspace_centre_x: 0.0
workspace_centre_y: 0.0
image_depth: 0.0687          # m, 459 rows × 0.15 mm
image_half_width: 0.0295     # m, 394 columns × 0.15 mm / 2
