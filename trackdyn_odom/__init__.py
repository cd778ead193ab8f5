"""trackdyn_odom: tracked-vehicle odometry from sprocket speeds with a steering dynamics model."""

__version__ = "0.1.0"
