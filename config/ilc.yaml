# ILC server parameters (bee_ilc.ilc.IlcParams; paper sec. 4.3-4.4, 5.6). Group "ilc".
ilc_server:
  ros__parameters:
    ilc:
      # ILC grid: 2 ms = the 500 Hz VICON rate (sec. 5.1). Measurements exist only there; a 10 kHz grid
      # would add 20x unknowns fitted to interpolated samples. Euler stability needs gamma * dt < 1.
      grid_dt_s: 0.002
      # Size of a significant error in each component of delta = X_dot - X_dot_ref (eq. 56), order
      # [X_dot m/s, X_ddot m/s^2, Z_dot m/s, Z_ddot m/s^2, theta_dot rad/s, theta_ddot rad/s^2, Gamma_dot m/s^3]:
      # 5 cm/s, 0.5 m/s^2 (5 cm/s over the ~0.1 s manoeuvre time scale) on the translational components;
      # kappa_i = kappa_gain / lambda_max / scale_i^2. Through the closed loop (closed_loop: true) theta_ddot
      # and Gamma_dot are the controller's high-gain outputs (K: ~4000 rad/s^2 per m of X error, ~500 per rad;
      # G_10 up to ~450 rad/s^2 per m/s^2 of thrust correction near the end): at 10 rad/s^2 / 150 m/s^3 they
      # set lambda_max ~2e4 (step 300x smaller) and the learning stalled (bench/perch_study.py). At 10 rad/s,
      # 1000 rad/s^2, 1500 m/s^3 (the noise level of twice-differentiated mocap) lambda_max ~60.
      delta_scale: [0.05, 0.5, 0.05, 0.5, 10.0, 1000.0, 1500.0]
      # Step as a fraction of the stability bound: eq. 59 holds (weighted norm) for 0 < kappa_gain < 2.
      kappa_gain: 1.0
      # (eq. 58-59 for the model in use: the gradient step never increases the model's |delta| iff
      # 0 < kappa_gain < 2; the ILC server logs the bound and each update's predicted |delta|.)
      # Zero-phase Gaussian smoothing of the correction (sigma, s); symmetric PSD, so it keeps eq. 59.
      smoothing_s: 0.004
      # Step rule. 'gradient' = eq. 57 with the fixed kappa above: in the closed loop it removed only
      # ~2 % of the X_dot error per flight (bench/perch_study.py: max X stayed ~5 cm over 8 flights).
      # 'gauss_newton' = 5 CG iterations on the weighted least-squares form of eq. 58 (early stopping
      # regularises); input_scale preconditions [T m/s^2, tau_bar rad/s^2] so that the torque channel,
      # which must learn the ~0.5-1 uNm wing-drag pitching moment (robot-parameters.md), is not starved
      # by the thrust channel. With it both seeds perch within 5 attempts (bench/perch_study.py).
      step_method: gauss_newton
      cg_iterations: 5
      input_scale: [0.1, 100.0]
      # |U_d_hat| clip: the thrust correction at half g; tau_bar at 1 uNm / J_j = 500 rad/s^2, the
      # torque authority of sec. 6.1 (a larger learned torque would only saturate the actuator).
      correction_limit: [5.0, 500.0]
      # Discard rule (sec. 4.4, 5.6): update only from attempts started in a stable hover.
      start_x_min_m: -0.01        # -1 cm <= X <= 1 cm from the hover setpoint (sec. 5.6)
      start_x_max_m: 0.01
      start_s_tau_max: 3.0        # rad/s, weighted |S_tau_hat| (eq. 27) in the last hover sample before the switch
                                  # to t0' (after it the reference jump adds ~1-2 rad/s); our choice, not in the paper
                                  # weights: the controller's modes.s_tau_weights (the hover gate's, one source)
                                  # an attempt flown with a derived gate (campaign.yaml hover_gate) is judged at this
                                  # times gate / modes.s_tau_gate_radps (bee_control.hover_gate.discard_s_tau_max)
      start_speed_max_mps: 0.1    # our choice
      start_tilt_max_rad: 0.2     # our choice (~11 deg)
      min_duration_s: 0.1         # flights with less usable data carry no useful update (our choice)
      # F through the tracking controller's feedback (F_cl = d X_dot / d U_ilc of x' = A x + B (K x + G u), K, G
      # finite differences of the real controller along the reference); false = the open-loop F of eq. 60-62.
      closed_loop: true
      # Feedback gains of the closed-loop F: the controller's (config/controller.yaml, group tracking).
      fb_gamma_per_s: 150.0          # thrust constant gamma (eq. 4, 23) [1/s]
      fb_k_gamma_per_s: 80.0         # K_Gamma (eq. 11) [1/s]
      fb_big_lambda: [40.0, 400.0]   # Lambda_1 [1/s], Lambda_2 [1/s^2] (eq. 8)
      fb_lambda: [8.5, 200.0, 1150.0]  # lambda_1..3 (eq. 13, sec. 6.1) [1/s, 1/s^2, 1/s^3]
      fb_inertia_kgm2: 2.0e-9        # J_j, pitch inertia [kg m^2]
      fb_k_tau_kgm2ps: 7.0e-8        # K_tau pitch (eq. 30, sec. 6.1) [kg m^2/s]
      fb_r33_min: 0.2                # R33 floor of the thrust law (eq. 23)
      fb_linearise_dt_s: 0.001       # K, G evaluated every 1 ms and interpolated (9 central differences each) [s]
      # Divergence guard (issue 14; sec. 5.6 "deteriorated flights"): a flight whose |delta| exceeds the base
      # flight's (the last estimate that did not deteriorate; compared over the samples both have) by more than
      # guard_margin + guard_sigmas * sigma is a deteriorated step: the step is retried from the base at
      # backtrack_factor of its length, after max_backtracks tries the base is flown again. sigma: the std of the
      # difference of two flights' |delta| from mocap noise, derived from guard_noise_floor (the X_ddot, Z_ddot
      # terms at ~2.3 each) and guard_correlation_s (the Savitzky-Golay window): ~0.55 for 0.4 s of data at
      # |delta| ~5 (measured: std 0.24 over 10 flights with one estimate, seed 1). See bee_ilc.ilc.DivergenceGuard.
      guard: true
      guard_noise_floor: 3.25
      guard_correlation_s: 0.03
      guard_sigmas: 2.0
      guard_margin: 0.3
      backtrack_factor: 0.5
      max_backtracks: 2
