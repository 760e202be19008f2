"""Using labels and predictions to correct ranges and positions; calibration."""

__all__: list[str] = []
