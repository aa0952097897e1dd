"""Calibration: identification of a built machine's errors from measurements (``identification``),
its consistency test and diagnosis (``checks``), validation on other poses (``validation``),
measurement files (``io``) and the report (``report``); ``base`` holds what they share."""
from pkmerror.calibration.identification import (Calibration, calibrate, cross_validate,
                                                 load_calibration, plan_measurements,
                                                 simulate_measurements)

__all__ = ["Calibration", "calibrate", "cross_validate", "load_calibration",
           "plan_measurements", "simulate_measurements"]
