"""datagen: data pipeline and dataset toolkit for contact-point grasp learning (Cai et al., CoRL 2022)."""

__version__ = "0.1.0"
