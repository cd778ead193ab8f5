# Clearpath Warthog on grass, on its four wheels (skid-steer), for the bundled DRIVE bags
# (test/data/warthog_drive). The dataset gives only the wheel radius (0.3 m) and the wheel
# baseline (1.08 m); everything else is a user's guess, as it would be for a real user:
# mass ~280 kg; I_z ~ m (1.52^2 + 1.38^2)/12 ~ 100 kg m^2 (a 1.52 m x 1.38 m box); wheelbase
# ~1.1 m, so each side's two wheels stand as two "road wheels" at x = +-0.55 m with a 0.15 m
# tyre patch (contact length 1.25 m); CoG height ~0.4 m; tyre width 0.25 m.
# Terrain values are starting points for grass (mu ~ 0.6: phi 31 deg; K 2 cm; f 0.05):
# `trackdyn-odom calibrate` fits them, and the kinematic baseline's multipliers, on drives
# with ground truth (the effective tread of this vehicle on grass is 1.8-2.1 m: heavy skid).
/**:   # any node name and namespace (see the README, "Parameter-file keys")
  ros__parameters:
    vehicle:
      mass_kg: 280.0
      yaw_inertia_kgm2: 100.0
      contact_length_m: 1.25
      tread_m: 1.08
      track_width_m: 0.25
      wheel_contact_length_m: 0.15
      sprocket_radius_m: 0.3
      cog_height_m: 0.4
      road_wheels: 2
    terrain:
      cohesion_pa: 0.0
      friction_angle_deg: 31.0
      shear_modulus_m: 0.02
      rolling_resistance: 0.05
      lateral_shear_ratio: 1.0
