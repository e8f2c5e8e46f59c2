# The default robot preset (config/robots/default.yaml links here; config/robots/ has the others).
# The TRUE robot, wall and floor of the plant simulator (bee_sim.plant.RobotParams,
# bee_sim.contact.WallParams / FloorParams). Groups "robot", "wall", "floor".
# Status of each value (shared/robot-parameters.md): P = stated in the paper, C = public
# RoboBee-lineage code, E = our estimate (configurable on purpose).
# Derived numbers of these defaults (bee_sim.plant.Plant.true_offsets / hover_trim):
#   tau_o = (-0.30, -0.37, -0.11) uNm, T_o = +0.13 m/s^2, eps = (0.04, -0.03) rad,
#   max T/W at the rail 1.68 (nominal model 1.70), hover drive ~ 113/117 V amplitude, +16 V bias.
plant_simulator:
  ros__parameters:
    robot:
      # ---- rigid body
      mass_kg: 1.0e-4                     # P: 100 mg with the 4 steel shims (sec. 5.5)
      inertia_kgm2: [2.0e-9, 1.9e-9, 0.5e-9]   # E: 80 mg values 1.42/1.34/0.45e-9 (C) + shims; 0.1 uNm -> 50 rad/s^2 (sec. 6.1)
      gravity_mps2: 9.81                  # P
      drag_coeff_nspm: 2.0e-4             # C: stroke-averaged wing drag b_w (dd292/Robofly, Fuller wind tunnel)
      rot_damping_n_m_s: [0.0, 0.0, 1.6e-8]  # E: extra damping; roll/pitch come from r_w x F, yaw ~ b_w r_cp^2
      tether_stiffness_npm: 0.0           # E: wire tether spring, off by default
      tether_anchor_m: [0.0, 0.0, 0.08]   # E: tether rest point (world)
      tether_damping_nspm: 0.0            # E: tether damping, off by default
      tether_attach_m: [0.0, 0.0, 0.0]    # E: tether attachment (body frame)
      torque_noise_n_m: [2.0e-8, 2.0e-8, 5.0e-8]  # E: OU torque noise; yaw is the unreliable axis (sec. 3)
      torque_noise_tau_s: 0.02            # E: noise correlation time (torque and force noise)
      force_noise_n: [0.0, 0.0, 0.0]      # E: OU force noise (body frame), off by default
      # landing-gear pads (x, y, z) x 4, body frame: bottom of the 13 mm body (C), +-1.5 mm (E, sec. 5.5)
      pad_positions_m: [1.5e-3, 1.5e-3, -7.0e-3, 1.5e-3, -1.5e-3, -7.0e-3,
                        -1.5e-3, 1.5e-3, -7.0e-3, -1.5e-3, -1.5e-3, -7.0e-3]
      # body/wing contact points (x, y, z) x 7 (E): top, front, back, wing tips mid-stroke and at full forward stroke
      body_points_m: [0.0, 0.0, 6.0e-3, 2.5e-3, 0.0, 0.0, -2.5e-3, 0.0, 0.0,
                      0.0, 14.0e-3, 10.0e-3, 0.0, -14.0e-3, 10.0e-3,
                      11.0e-3, 7.0e-3, 10.0e-3, 11.0e-3, -7.0e-3, 10.0e-3]
      # ---- nominal actuator calibration (what the mapper assumes; pairs are (left, right))
      v_mid_v: 150.0                      # P: mid-rail of the 300 V rail (sec. 2.1)
      v_rail_v: 300.0                     # P: sec. 2.1
      carrier_hz: 120.0                   # P: flapping at the 120 Hz resonance (sec. 2.1)
      gain_rad_per_v: [2.8e-3, 2.8e-3]    # E: 150 V amplitude at resonance (x 1/(2 zeta) = 2.5) -> 60 deg stroke
      resonance_hz: [120.0, 120.0]        # P: sec. 2.1
      damping_ratio: [0.2, 0.2]           # C: ~0.2 (pathyun/drake), second-order model (P, sec. 2.1)
      lag_s: [0.0, 0.0]                   # E: nominal model has no piezo lag
      stroke_offset_rad: [0.0, 0.0]       # E: nominal mean stroke centred
      drag_asymmetry: [0.0, 0.0]          # E: nominal half-strokes symmetric
      lift_coeff_ns2: 2.661e-9            # E: k_L so that T/W = 1.7 at 150 V (k_L w^2 Phi^2 = 1.7 m g, Phi = 1.05 rad)
      drag_coeff_ns2: 2.5e-9              # E: k_D = 0.94 k_L (C_D/C_L at ~45 deg angle of attack)
      r_cp_m: 9.0e-3                      # E: spanwise centre of pressure (3 cm span, r2 ~ 0.6 R + root)
      h_w_m: 1.0e-2                       # C: aero centre ~9 mm above CoM; E: +1 mm CoM shift from the shims
      thrust_misalignment_rad: [0.0, 0.0] # nominal eps_i, eps_j = 0 (the controller estimates them)
      # ---- true deviations from the nominal calibration = the unknowns (sec. 3.3, 6.1)
      gain_error_frac: [0.07, -0.02]      # E: per-wing gain error -> roll offset
      resonance_error_hz: [-1.0, 1.5]     # E: per-wing resonance error -> roll and thrust offset
      damping_ratio_error: [0.0, 0.0]     # E: true damping ratio = nominal (sets the true gamma of eq. 4)
      lag_error_s: [1.5e-4, 1.5e-4]       # E: true piezo/amplifier lag (0.14 rad at 120 Hz), unmodelled
      stroke_offset_error_rad: [0.0, -0.01]  # E: mechanical mean-stroke offset -> pitch offset
      drag_asymmetry_error: [0.02, -0.01] # E: half-stroke drag asymmetry -> yaw offset (~0.1 uNm)
      lift_coeff_error_frac: -0.05        # E: true k_L 5 % low -> thrust offset
      thrust_misalignment_error_rad: [0.04, -0.03]  # P: eps ~0.1-0.2 rad discussed (sec. 3.3, 6.1); E: value
      # ---- between flights: drift with sim.drift_between_flights, repair on StartFlight.repair_seed
      #      (./bee perch --set campaign.repair_before_iteration=N)
      drift_gain_sigma_frac: 0.003        # E: per-flight random walk (hinge fatigue, sec. 5.6)
      drift_stroke_offset_sigma_rad: 0.002  # E
      drift_resonance_sigma_hz: 0.2       # E
      repair_gain_sigma_frac: 0.03        # E: new wings/hinges change the operating point (sec. 5.6, 6.1)
      repair_stroke_offset_sigma_rad: 0.03  # E
      repair_resonance_sigma_hz: 2.0      # E
      repair_misalignment_sigma_rad: 0.03 # E
    wall:
      enabled: true
      x_m: 0.104                          # P: wall 10.4 cm from the hover setpoint (sec. 5.6)
      disc_hold_mass_kg: 2.3e-4           # P: one 2 mm steel-shim disc holds 230 mg (sec. 5.5)
      capture_range_m: 3.0e-4             # E: sheet field decays faster than r^-3 (sec. 5.5): acts only at contact
      pad_restitution: 0.3                # E
      body_restitution: 0.4               # E
      friction_coeff: 0.5                 # E
      max_pad_facing_rad: 0.8727          # E: 50 deg; sec. 5.6 first contact at ~45 deg tilt still perched
      min_pads: 1                         # E: one disc holds 2.3x the 100 mg robot
      settle_s: 0.04                      # E: gravity pivots the robot flush in ~40 ms
      bounce_min_speed_mps: 0.02          # E
      detach_steps: 50                    # E: 5 ms without touching ends a slide / an impact
    floor:
      enabled: true
      z_m: 0.0                            # E: hover setpoint 5-10 cm above
      landing_max_tilt_rad: 0.5236        # E: 30 deg
      landing_max_speed_mps: 0.5          # E
      liftoff_clearance_m: 5.0e-4         # E
