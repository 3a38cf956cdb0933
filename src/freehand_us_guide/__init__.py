"""Guidance for freehand 3D ultrasound: voxel map, planner, simulation and reconstruction."""
