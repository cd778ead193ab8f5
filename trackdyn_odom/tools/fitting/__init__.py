"""Fitting and cross-validation: least-squares calibration (``calibration``), the
cross-validated choice (``crossval``), ground-truth latency (``latency``), the gyro's
offline twin (``gyroaid``). Uses :mod:`..io` and :mod:`..metrics`."""

__all__ = ["calibration", "crossval", "gyroaid", "latency"]
