"""Closed-loop evaluation: complete simulated sessions per phantom × strategy × voxel size × seed,
scored against ground truth (metrics, ROS-free), run through the product's launch file (runner)
and summarised as tables, plots and a JSON file (report)."""
