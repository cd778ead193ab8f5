# Terrain 'grip' of the peer_tracked vehicle (config/peer_tracked.yaml): a terrain library file (doc/terrains.md),
# written by: trackdyn-odom calibrate BAG --params config/peer_tracked.yaml --output config/grip.yaml
# Fitted by trackdyn-odom calibrate on 1 bag(s):
#   test/data/peer_tracked_terrain/grip_general
# base parameters: config/peer_tracked.yaml
#   test/data/peer_tracked_terrain/grip_general: truth delay 0.0 s (gyro)
# cross-validation: 1 train bag: cross-validated over 3 pieces of it in time
#   dynamics: objective rates, shrinkage 1 chosen by cross-validation (0.49 % of distance held out, 14.81 % with the start values; paired t -3.48 over 10 held-out 10 s windows, the start is refused as better only above 2)
#     held-out relative pose error over 10 s windows [% of distance]: start 14.81, rates@0.5 3.85, rates@1 0.49, trajectory@0.5 3.44, trajectory@1 0.88
#     twist noise: sigma v_x 0.004 m/s, v_y 0.002 m/s, omega 0.10 deg/s; drive-long scale error: speed 0.0 %, yaw rate 1.1 % (held out, correlation time 1e+06 s); twist error correlation time 2.965 s, chosen so that the twist noise alone holds 95 % of the held-out folds' truth samples; with the scale error (sized and its T chosen on the same folds) they hold 100.0 %
#   kinematic: objective trajectory, shrinkage 0.5 chosen by cross-validation (5.58 % of distance held out, 12.97 % with the start values; paired t -3.23 over 10 held-out 10 s windows, the start is refused as better only above 2)
#     held-out relative pose error over 10 s windows [% of distance]: start 12.97, rates@0.5 6.32, rates@1 7.24, trajectory@0.5 5.58, trajectory@1 7.28
#     twist noise: sigma v_x 0.194 m/s, v_y 0.019 m/s, omega 4.86 deg/s; drive-long scale error: speed 2.5 %, yaw rate 6.6 % (held out, correlation time 1e+06 s); twist error correlation time 0.06165 s, chosen so that the twist noise alone holds 95 % of the held-out folds' truth samples; with the scale error (sized and its T chosen on the same folds) they hold 100.0 %
# gyro (/imu/data): imu_yaw_scale 0.98711, fitted against the truth heading over 20 s windows
# residuals (RMS)                  dynamics before    after  kinematic before    after
#   yaw rate [deg/s]                        7.6405   0.1028            5.6289   4.6618
#   speed [m/s]                             0.2908   0.0040            0.1942   0.1946
#   window drift [m]                        1.1491   0.0244            2.8021   2.4338
#   window heading [deg]                   21.0443   0.3252           17.4232   8.1550
#   mean |yaw-rate error| [deg/s]            2.8761   0.0542            2.4742   1.2461
# dynamics model:
# parameters                     initial      fitted   +- 1 sigma
#   terrain.shear_modulus_m          0.001   0.0017553    1.74e-05
#   terrain.lateral_shear_ratio          1      1.1057    0.000596
#   terrain.rolling_resistance           0  0.00066461    8.29e-05
#   terrain.friction_angle_deg        5.71      19.135     0.00406
# correlations
#   terrain.shear_modulus_m        1.00   0.64  -0.19  -0.17
#   terrain.lateral_shear_ratio    0.64   1.00  -0.06  -0.22
#   terrain.rolling_resistance    -0.19  -0.06   1.00   0.14
#   terrain.friction_angle_deg    -0.17  -0.22   0.14   1.00
# (100 model evaluations)
# kinematic model:
# parameters                     initial      fitted   +- 1 sigma
#   kinematic.tread_multiplier           1      1.1744       0.175
#   kinematic.left_speed_multiplier         1      1.0028       0.146
#   kinematic.right_speed_multiplier         1      1.0019       0.145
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
      friction_angle_deg: 19.1353
      shear_modulus_m: 0.0017553
      rolling_resistance: 0.000664605
      lateral_shear_ratio: 1.10571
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
      tread_multiplier: 1.08722
      left_speed_multiplier: 1.00138
      right_speed_multiplier: 1.00097
      icr_longitudinal_m: 0.0
    twist_covariance_diagonal:
    - 1.801e-05
    - 5.394e-06
    - 1000000.0
    - 1000000.0
    - 1000000.0
    - 3.217e-06
    twist_error_correlation_s: 2.965
    twist_scale_error:
    - 0.0003341
    - 0.01074
    twist_scale_correlation_s: 1000000.0
    kinematic_twist_covariance_diagonal:
    - 0.03783
    - 0.000366
    - 1000000.0
    - 1000000.0
    - 1000000.0
    - 0.007193
    kinematic_twist_error_correlation_s: 0.06165
    kinematic_twist_scale_error:
    - 0.02473
    - 0.06578
    kinematic_twist_scale_correlation_s: 1000000.0
    imu_yaw_scale: 0.98711
