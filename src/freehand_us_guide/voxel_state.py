"""Voxel states of the guidance map, named once (the order matters: a higher state wins when
several pixels of one image land in the same voxel)."""
import numpy as np

UNKNOWN = np.uint8(0)     # never observed, or only in an acoustic shadow
BACKGROUND = np.uint8(1)  # observed, nothing of interest
INCLUSION = np.uint8(2)   # observed target tissue (bright, 5×5 max above threshold)
OBSTACLE = np.uint8(3)    # high-attenuation structure that casts a shadow

NAMES = {int(UNKNOWN): "unknown", int(BACKGROUND): "background",
         int(INCLUSION): "inclusion", int(OBSTACLE): "obstacle"}
