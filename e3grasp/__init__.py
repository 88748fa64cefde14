"""e3grasp: E3GNet 6-DoF grasp detection as a service."""

__version__ = "0.1.0"
