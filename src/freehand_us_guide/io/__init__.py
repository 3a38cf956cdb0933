"""File formats: MetaImage and PLUS sequences in, NIfTI / MetaImage / point clouds / voxel maps out."""
