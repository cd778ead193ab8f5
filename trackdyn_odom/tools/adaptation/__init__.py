"""Online adaptation and its offline outage protocol (``adapt``). Uses :mod:`..io`,
:mod:`..metrics` and :mod:`..fitting`."""

__all__ = ["adapt"]
