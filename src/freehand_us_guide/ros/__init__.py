"""ROS wiring of the core: parameters → config, message conversions, node classes."""
