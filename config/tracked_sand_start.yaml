# A new user's start for the bundled simulator runs (test/data/peer_tracked): the vehicle's
# stated geometry with a terrain copied from a paper, *not* the simulator's own ground model
# (which a user of a real vehicle never has). This is the start of the README's
# "sand-like start" row of the held-out accuracy table and of its test.
# Geometry, stated by the simulator (mfocchi/tracked_robot_simulator defaults,
# test/data/README.md, as config/peer_tracked.yaml): mass 61.05 kg, I_z 4.5 kg m^2,
# tread 0.606 m, track length in contact 0.5 m, track width 0.1 m, sprocket radius 0.0856 m.
# Guesses (not stated anywhere): 6 road wheels per track, each 0.08 m of contact; CoG height
# 0.1 m; approach/departure angles 0.
# Terrain: config/sand.yaml (Jia et al. 2024, Table 1), copied: phi 31.1 deg, K 12 mm,
# c 1.3 Pa (as config/sand.yaml: the paper prints 1.3 Pa), f 0.065, kappa 1 (isotropic).
# The simulator's ground is in fact mu 0.1 (phi 5.71 deg), K 1 mm, f 0, h 0: calibrate fits
# K, kappa, f and phi from here.
/**:   # any node name and namespace (see the README, "Parameter-file keys")
  ros__parameters:
    vehicle:
      mass_kg: 61.05
      yaw_inertia_kgm2: 4.5
      contact_length_m: 0.5
      tread_m: 0.606
      track_width_m: 0.1
      wheel_contact_length_m: 0.08
      sprocket_radius_m: 0.0856
      cog_height_m: 0.1
      road_wheels: 6
      approach_angle_deg: 0.0
      departure_angle_deg: 0.0
    terrain:
      cohesion_pa: 1.3
      friction_angle_deg: 31.1
      shear_modulus_m: 0.012
      rolling_resistance: 0.065
      lateral_shear_ratio: 1.0
