"""Evaluation metrics: replay of a bag through the node's stepping code, the paper's
metrics and plots (``replay``). Uses :mod:`..io`."""

__all__ = ["replay"]
