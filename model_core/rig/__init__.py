"""The rig wing: pure numpy rig math (rotations, retargeting, fitting, mapping, contacts), tested without Blender."""
