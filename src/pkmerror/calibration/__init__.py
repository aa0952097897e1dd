"""pkmerror.calibration.identification."""
