# Perching reference generator (bee_ilc.make_trajectory; paper sec. 4.2, 5.4, eq. 45-50).
# Regenerate the committed reference with:
#   PYTHONPATH=ros2_ws/src/bee_control:ros2_ws/src/bee_ilc python -m bee_ilc.make_trajectory \
#       --config config/trajectory.yaml --output config/perch_reference.npz
# and verify it is reproducible with --check.
make_trajectory:
  ros__parameters:
    model:                       # eq. 45 constants
      xi_per_s: 2.0              # 1/s, b_w/m = 2.0e-4 N s/m / 100 mg (robot-parameters.md; estimate E)
      gamma_per_s: 150.0         # 1/s, eq. 4 thrust lag; ~6.7 ms = the simulated resonator's envelope lag (E)
      g_mps2: 9.81
    poly:                        # eq. 47 structure and the grid
      duration_s: 0.65           # sec. 5.4
      dt_s: 1.0e-4               # 10 kHz = controller rate (sec. 5.1); also the integration step
      n_gamma: 8                 # N_Gamma (sec. 5.4)
      n_tau: 12                  # N_tau (sec. 5.4); b_0 = 0 always
      fix_hover_start: true      # a_0 = sqrt(g), a_1 = 0: starts at the hover equilibrium (our choice)
    hand:                        # hand-designed start (sec. 5.4: ~12 cm in 0.65 s; terminal X velocity < 0)
      tilt_rad: 0.16             # forward tilt (theta = -0.16 rad, k towards the wall)
      tilt_ramp_s: 0.2           # quintic ramp 0 -> -tilt
      swing_start_s: 0.5         # quintic swing -tilt -> terminal tilt over the last 0.15 s
      terminal_tilt_rad: 1.5708  # 90 deg
      thrust_max_mps2: 11.77     # Gamma = g / cos(theta) capped at 1.2 g
    cost:                        # eq. 46; order [X, X_dot, Z, Z_dot, theta, theta_dot, Gamma, T, tau_bar]
      # Lambda_g: altitude (Z) and soft input bounds (T, tau_bar)
      running_weights: [0.0, 0.0, 300.0, 0.0, 0.0, 0.0, 0.0, 3.0e-2, 1.0e-4]
      # Centre of the running quadratic. Eq. 46 as printed centres it on 0; with T centred on 0 the
      # optimiser cuts the thrust to ~0 for the last ~60 ms (a ballistic rotation with no torque
      # authority, since tau_bar = Gamma * p_b). Centring T on 5 m/s^2 keeps T >= ~1.6 m/s^2.
      running_offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0, 0.0]
      lambda_g: 0.0                                                    # running X_dot reward (unused)
      terminal_weights: [10000.0, 10.0, 1000.0, 0.0, 100.0, 0.0, 0.0]  # Lambda_gtf
      terminal_ref: [0.114, 0.0, 0.0, 0.0, 1.5708, 0.0, 9.81]          # X_tf,ref: 11.4 cm, 90 deg
      lambda_gtf: 2.0            # terminal X_dot reward; with Lambda_gtf[X_dot] = 10 it favours ~0.1 m/s
    optimiser:                   # eq. 50 with Levenberg-Marquardt damping
      eta: 1.0
      iterations: 100
      damping_init: 1.0e-3
      rel_tol: 1.0e-9
