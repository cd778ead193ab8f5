"""Simulation and scenarios: track-speed input sequences (``scenarios``), synthetic
scenario bags with model-made truth (``scenario_bags``), the offline CSV simulator
(``simulate``). Uses :mod:`..io`."""

__all__ = ["scenario_bags", "scenarios", "simulate"]
