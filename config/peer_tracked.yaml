# The small tracked robot of the independent simulator the bundled peer_tracked bags come from
# (mfocchi/tracked_robot_simulator, its default parameters, test/data/README.md): what a user
# knows of the vehicle before calibrating. Mass 61.05 kg, I_z 4.5 kg m^2, tread 0.606 m,
# track length 0.5 m, width 0.1 m, sprocket radius 0.0856 m. Its ground model has a uniform
# pressure (no load transfer: h = 0), Coulomb-like shear tau = sigma mu (1 - exp(-j/K)) with
# mu = 0.1 (phi = atan 0.1 = 5.71 deg) and K = 1 mm, and no rolling resistance. Four road
# wheels of 0.125 m spread the track's contact evenly over its length.
# Terrain values are starting points: `trackdyn-odom calibrate` fits K, kappa, f and phi.
/**:   # any node name and namespace (see the README, "Parameter-file keys")
  ros__parameters:
    vehicle:
      mass_kg: 61.05
      yaw_inertia_kgm2: 4.5
      contact_length_m: 0.5
      tread_m: 0.606
      track_width_m: 0.1
      wheel_contact_length_m: 0.125
      sprocket_radius_m: 0.0856
      cog_height_m: 0.0
      road_wheels: 4
    terrain:
      cohesion_pa: 0.0
      friction_angle_deg: 5.71
      shear_modulus_m: 0.001
      rolling_resistance: 0.0
      lateral_shear_ratio: 1.0
