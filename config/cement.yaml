# Terrain "cement" (concrete pavement): A STARTING POINT TO CALIBRATE, not measured values.
# The paper (Jia et al. 2024, section 3.3) drove on cement but gives no terrain parameters for
# it, and shear-displacement (Bekker-Janosi) tables cover soils, not pavement. These values
# describe a hard, high-friction surface in the model's terms: no cohesion, tan(phi) = 0.75
# (rubber track pads on dry concrete, friction coefficient about 0.7-0.8), a small shear
# deformation modulus (stiff ground, K = 5 mm), rolling resistance 0.03 and reduced lateral
# shear (kappa = 0.6). Run `trackdyn-odom calibrate` on a few minutes of RTK on your pavement
# before relying on them; the vehicle is the paper's (Table 1).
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
    terrain:
      cohesion_pa: 0.0
      friction_angle_deg: 36.9
      shear_modulus_m: 0.005
      rolling_resistance: 0.03
      lateral_shear_ratio: 0.6
