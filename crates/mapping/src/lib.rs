//! `sightline-mapping`: the voxel map (occupancy, last-observed stamps, coverage), the shared FOV frustum, the distance field and the swept volume.
