"""Grasp labels: per-object antipodal grasps (cached once) and per-scene collision labels."""
