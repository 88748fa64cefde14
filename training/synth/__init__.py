"""Synthetic cluttered tabletop scenes in the GraspNet-1Billion layout (see README.md beside this file)."""
