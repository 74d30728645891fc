"""Motion data: BVH, forward kinematics, datasets of pairs, resampling, augmentation."""
