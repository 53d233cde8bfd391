"""The mapping stage: robot logs into a semantic voxel map with range-based fusion."""
