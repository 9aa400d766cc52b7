"""Finite-element airframe generator (pyfe3d assembly) for the full-scale aircraft example."""
from .aircraft import AircraftConfig, AircraftFeModel, Attachment, build_aircraft

__all__ = ["AircraftConfig", "AircraftFeModel", "Attachment", "build_aircraft"]
