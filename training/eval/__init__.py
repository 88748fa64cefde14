"""GraspNet-style evaluation: force closure, per-view scoring, toy primitives."""
