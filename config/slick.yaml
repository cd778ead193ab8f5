# Terrain 'slick' of the peer_tracked vehicle (config/peer_tracked.yaml): a terrain library file (doc/terrains.md),
# written by: trackdyn-odom calibrate BAG --params config/peer_tracked.yaml --output config/slick.yaml
# Fitted by trackdyn-odom calibrate on 1 bag(s):
#   test/data/peer_tracked/general
# base parameters: config/peer_tracked.yaml
#   test/data/peer_tracked/general: truth delay 0.0 s (no gyro in the bag: not estimated, 0 used (give it with --truth-delay S))
# cross-validation: 1 train bag: cross-validated over 3 pieces of it in time
#   dynamics: objective rates, shrinkage 1 chosen by cross-validation (0.75 % of distance held out, 2.21 % with the start values; paired t -3.04 over 10 held-out 10 s windows, the start is refused as better only above 2)
#     held-out relative pose error over 10 s windows [% of distance]: start 2.21, rates@0.5 1.46, rates@1 0.75, trajectory@0.5 0.94, trajectory@1 1.10
#     twist noise: sigma v_x 0.006 m/s, v_y 0.015 m/s, omega 0.25 deg/s; drive-long scale error: speed 0.3 %, yaw rate 2.1 % (held out, correlation time 1e+06 s); twist error correlation time 0.9462 s, chosen so that the twist noise alone holds 95 % of the held-out folds' truth samples; with the scale error (sized and its T chosen on the same folds) they hold 100.0 %
#   kinematic: objective trajectory, shrinkage 0.5 chosen by cross-validation (18.28 % of distance held out, 19.91 % with the start values; paired t -0.63 over 10 held-out 10 s windows, the start is refused as better only above 2)
#     held-out relative pose error over 10 s windows [% of distance]: start 19.91, rates@0.5 21.00, rates@1 24.60, trajectory@0.5 18.28, trajectory@1 21.92
#     twist noise: sigma v_x 0.398 m/s, v_y 0.130 m/s, omega 9.69 deg/s; drive-long scale error: speed 10.6 %, yaw rate 18.2 % (held out, correlation time 1e+06 s); twist error correlation time 0.3184 s, chosen so that the twist noise alone holds 95 % of the held-out folds' truth samples; with the scale error (sized and its T chosen on the same folds) they hold 100.0 %
# residuals (RMS)                  dynamics before    after  kinematic before    after
#   yaw rate [deg/s]                        0.4784   0.2530           10.2785   9.4499
#   speed [m/s]                             0.0037   0.0062            0.3914   0.3933
#   window drift [m]                        0.0881   0.0452            8.7613   9.2241
#   window heading [deg]                    2.0517   0.7050           42.9067  37.9490
#   mean |yaw-rate error| [deg/s]            0.3297   0.1217            4.6084   3.9585
# dynamics model:
# parameters                     initial      fitted   +- 1 sigma
#   terrain.shear_modulus_m          0.001  0.00055721    7.43e-06
#   terrain.lateral_shear_ratio          1      1.1134    0.000925
#   terrain.rolling_resistance           0   0.0013822    3.39e-05
#   terrain.friction_angle_deg        5.71      5.6398     0.00185
# correlations
#   terrain.shear_modulus_m        1.00  -0.19  -0.21  -0.26
#   terrain.lateral_shear_ratio   -0.19   1.00   0.32  -0.45
#   terrain.rolling_resistance    -0.21   0.32   1.00   0.04
#   terrain.friction_angle_deg    -0.26  -0.45   0.04   1.00
# (53 model evaluations)
# kinematic model:
# parameters                     initial      fitted   +- 1 sigma
#   kinematic.tread_multiplier           1      1.1845       0.829
#   kinematic.left_speed_multiplier         1       1.007       0.687
#   kinematic.right_speed_multiplier         1       1.004       0.685
# correlations
#   kinematic.tread_multiplier     1.00   0.98   0.98
#   kinematic.left_speed_multiplier   0.98   1.00   1.00
#   kinematic.right_speed_multiplier   0.98   1.00   1.00
# warning: kinematic.tread_multiplier and kinematic.left_speed_multiplier are strongly correlated (+0.98): the bags cannot separate them
# warning: kinematic.tread_multiplier and kinematic.right_speed_multiplier are strongly correlated (+0.98): the bags cannot separate them
# warning: kinematic.left_speed_multiplier and kinematic.right_speed_multiplier are strongly correlated (+1.00): the bags cannot separate them
# (25 model evaluations)
/**:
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
      approach_angle_deg: 0.0
      departure_angle_deg: 0.0
    terrain:
      cohesion_pa: 0.0
      friction_angle_deg: 5.63983
      shear_modulus_m: 0.00055721
      rolling_resistance: 0.00138221
      lateral_shear_ratio: 1.11337
    model:
      min_track_speed_mps: 0.05
      rolling_sign_eps_mps: 0.05
      quadrature_points: 5
      shear_displacement: resultant
      abs_tolerance_mps: 2.0e-05
      rel_tolerance: 0.0001
      max_substeps: 2000
    kinematic:
      model: differential
      tread_multiplier: 1.09225
      left_speed_multiplier: 1.00351
      right_speed_multiplier: 1.00202
      icr_longitudinal_m: 0.0
    twist_covariance_diagonal:
    - 3.719e-05
    - 0.000218
    - 1000000.0
    - 1000000.0
    - 1000000.0
    - 1.949e-05
    twist_error_correlation_s: 0.9462
    twist_scale_error:
    - 0.003419
    - 0.02052
    twist_scale_correlation_s: 1000000.0
    kinematic_twist_covariance_diagonal:
    - 0.1586
    - 0.01692
    - 1000000.0
    - 1000000.0
    - 1000000.0
    - 0.0286
    kinematic_twist_error_correlation_s: 0.3184
    kinematic_twist_scale_error:
    - 0.1061
    - 0.1823
    kinematic_twist_scale_correlation_s: 1000000.0
