"""deftrack: environment stiffness estimation and deformation-tracking analysis of interaction logs."""

__version__ = "0.1.0"
