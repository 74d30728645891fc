"""ReMoS reactive motion synthesis in plain PyTorch and NumPy (never imports bpy)."""
__version__ = "0.1.0"
