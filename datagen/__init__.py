"""Synthetic RGBD datasets of articulated objects with part-level labels."""

__version__ = "0.1.0"
