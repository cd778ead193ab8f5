# norlab's "marmotte", a SuperDroid HD2 tracked UGV on rubber tracks with its sensor payload,
# on snow (the DRIVE "boreal" site, 2024-01-25), for the bundled marmotte_boreal bags
# (test/data/marmotte_boreal). The dataset gives only the effective sprocket radius
# (0.116702 m) and DRIVE's own calibrated baseline (0.592723 m, an *effective* tread of its
# kinematic model, so a skid-inflated figure). Everything else below is a user's GUESS, as it
# would be for a real user, from the HD2's published outline (about 0.8 m long, 0.6 m wide):
# - mass ~60 kg (the HD2 with a lidar/computer payload: "some tens of kg");
# - I_z ~ m (0.8^2 + 0.6^2)/12 ~ 5 kg m^2 (a uniform 0.8 m x 0.6 m box);
# - tread (track centre-line spacing) ~0.5 m: 0.6 m outer width less one ~0.1 m track width;
# - contact length ~0.6 m of the 0.8 m hull, over 4 road wheels of 0.15 m each (a rubber track
#   spreads the load between the wheels: the patches together cover the contact length);
# - CoG height ~0.2 m.
# Terrain values are starting points for packed snow (Wong, Theory of Ground Vehicles: snow has
# a low cohesion and phi ~ 20-30 deg, K ~ 2.5-4 cm; tracks on snow f ~ 0.05-0.1); here
# cohesion 0 and phi 25 deg, K 3 cm, f 0.08, kappa 1: `trackdyn-odom calibrate` fits them,
# and the kinematic baselines' multipliers, on drives with ground truth.
/**:   # any node name and namespace (see the README, "Parameter-file keys")
  ros__parameters:
    vehicle:
      mass_kg: 60.0
      yaw_inertia_kgm2: 5.0
      contact_length_m: 0.6
      tread_m: 0.5
      track_width_m: 0.1
      wheel_contact_length_m: 0.15
      sprocket_radius_m: 0.116702
      cog_height_m: 0.2
      road_wheels: 4
    terrain:
      cohesion_pa: 0.0
      friction_angle_deg: 25.0
      shear_modulus_m: 0.03
      rolling_resistance: 0.08
      lateral_shear_ratio: 1.0
