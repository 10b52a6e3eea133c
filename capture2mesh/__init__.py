"""capture2mesh: phone video of an object → VR-ready mesh, with Hi-NeuS at its core."""

__version__ = "0.1.0"
