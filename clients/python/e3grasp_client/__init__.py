"""Thin Python client for the e3grasp service (REST + gRPC) and the numpy-only ``Grasps`` type."""

from e3grasp_client.grasps import Grasps, matrix_to_quaternion, quaternion_to_matrix

__all__ = ["Grasps", "matrix_to_quaternion", "quaternion_to_matrix"]
__version__ = "0.1.0"
