"""SPCP: spray-painting color prediction and trajectory optimization (Wang et al.)."""
__version__ = "0.1.0"
