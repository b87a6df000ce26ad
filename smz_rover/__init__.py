"""smz-rover: Safe Maneuvering Zone guidance for skid-steer ArduPilot rovers."""

__version__ = "0.1.0"
