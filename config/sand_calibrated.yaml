# Terrain "sand" calibrated: config/sand.yaml (paper Table 1) with K, kappa, f and phi
# fitted by `trackdyn-odom calibrate` on all ten steady circular runs of the paper's
# Table 2, rebuilt as bags as MODEL.md section 7 describes (truth: a circle of radius R
# at v_th; track speeds from the kinematic model's yaw-rate error;
# trackdyn_odom.scenario_bags.write_circle_run_bag). Held out (fit on odd runs, test on
# even, and back) the mean yaw-rate error is 0.08 and 0.22 deg/s (paper: 0.325 in-sample,
# kinematic 2.14). phi ends at its bound and correlates with K: these runs do not
# separate them; refit on your own site with RTK.
# residuals (RMS)               before       after
#   yaw rate [deg/s]               4.2109      0.0631
#   speed [m/s]                    0.0293      0.0222
#   5 s window drift [m]           1.8714      0.2696
#   mean |yaw-rate error| [deg/s]   4.0345      0.0505
# parameters                     initial      fitted   +- 1 sigma
#   terrain.shear_modulus_m          0.012    0.059702    0.000384
#   terrain.lateral_shear_ratio          1     0.32027     0.00024
#   terrain.rolling_resistance       0.065    0.063497    0.000289
#   terrain.friction_angle_deg        31.1          45       0.119
# correlations
#   terrain.shear_modulus_m        1.00  -0.21  -0.66   0.99
#   terrain.lateral_shear_ratio   -0.21   1.00  -0.53  -0.32
#   terrain.rolling_resistance    -0.66  -0.53   1.00  -0.55
#   terrain.friction_angle_deg     0.99  -0.32  -0.55   1.00
# warning: terrain.friction_angle_deg = 45 ended at its bound [5, 45]
# warning: terrain.shear_modulus_m and terrain.friction_angle_deg are strongly correlated (+0.99): the bags cannot separate them
# (77 model evaluations)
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
      friction_angle_deg: 45.0
      shear_modulus_m: 0.0597025
      rolling_resistance: 0.063497
      lateral_shear_ratio: 0.32027
    model:
      min_track_speed_mps: 0.05
      rolling_sign_eps_mps: 0.05
      quadrature_points: 5
      shear_displacement: resultant
      abs_tolerance_mps: 2.0e-05
      rel_tolerance: 0.0001
      max_substeps: 2000
