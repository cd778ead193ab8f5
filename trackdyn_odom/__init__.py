"""trackdyn_odom: tracked-vehicle odometry from sprocket speeds with a steering dynamics model."""


def __getattr__(name: str) -> str:
    """``__version__``: the installed distribution's, which setup.py takes from package.xml
    (the one place it is written); looked up on first use, so that importing the package stays
    cheap."""
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(__name__)
    except PackageNotFoundError:     # a checkout on PYTHONPATH without an install
        return "0+unknown"
