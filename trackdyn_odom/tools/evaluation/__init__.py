"""Evaluation: the ``evaluate`` comparison of every model, calibrated on train bags and
reported on test bags (``evaluate``), and the benchmarks (``bench``). Uses every other
subpackage."""

__all__ = ["bench", "evaluate"]
