"""crl: causal representation learning of depth images for multi-UAV collision avoidance."""

__version__ = "0.1.0"
