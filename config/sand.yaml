# Terrain "sand" and the test vehicle of Jia et al. (2024), "Position Estimation Method for
# Unmanned Tracked Vehicles Based on a Steering Dynamics Model", World Electr. Veh. J. 15, 120,
# Table 1, copied exactly (c is printed as 1.3 Pa; K = 1.2 cm). Values the paper does not give
# use the defaults of MODEL.md section 2: approach/departure angles 0 (tension effect off),
# evenly spaced road wheels, isotropic lateral shear (kappa = 1).
# Note (MODEL.md section 7): with these uncalibrated values the model under-predicts turning on
# the paper's own circle runs; calibrate K and kappa for real use.
/**:   # any node name and namespace (see the README, "Parameter-file keys")
  ros__parameters:
    vehicle:
      mass_kg: 13000.0
      yaw_inertia_kgm2: 4500.0
      contact_length_m: 2.78
      tread_m: 1.64
      track_width_m: 0.28
      wheel_contact_length_m: 0.12
      sprocket_radius_m: 0.183
      cog_height_m: 1.059
      road_wheels: 4
      approach_angle_deg: 0.0
      departure_angle_deg: 0.0
    terrain:
      cohesion_pa: 1.3
      friction_angle_deg: 31.1
      shear_modulus_m: 0.012
      rolling_resistance: 0.065
      lateral_shear_ratio: 1.0
    model:
      min_track_speed_mps: 0.05
      rolling_sign_eps_mps: 0.05
      quadrature_points: 5
