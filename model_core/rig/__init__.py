"""Rig math, numpy only: rotations, retargeting, fitting, mapping, contact cleanup."""
