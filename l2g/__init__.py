"""l2g-exp: a reproducibility suite for "End-to-End Learning to Grasp via Sampling from
Object Point Clouds" (L2G)."""

__version__ = "0.1.0"
