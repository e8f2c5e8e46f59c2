# ILC server parameters (bee_ilc.ilc.IlcParams; paper sec. 4.3-4.4, 5.6). Group "ilc".
ilc_server:
  ros__parameters:
    ilc:
      # ILC grid: 2 ms = the 500 Hz VICON rate (sec. 5.1). Measurements exist only there; a 10 kHz grid
      # would add 20x unknowns fitted to interpolated samples. Euler stability needs gamma * dt < 1.
      grid_dt_s: 0.002
      # Size of a significant error in each component of delta = X_dot - X_dot_ref (eq. 56), order
      # [X_dot m/s, X_ddot m/s^2, Z_dot m/s, Z_ddot m/s^2, theta_dot rad/s, theta_ddot rad/s^2, Gamma_dot m/s^3]:
      # 5 cm/s, 0.5 m/s^2 (5 cm/s over the ~0.1 s manoeuvre time scale), 1 rad/s, 10 rad/s^2, and
      # 150 m/s^3 = 1 m/s^2 (~10 % g) over the thrust lag 1/gamma. kappa_i = kappa_gain / lambda_max / scale_i^2,
      # so every component counts O(1) per significant error; SI weights would let Gamma_dot and theta_ddot
      # (hundreds) drown the cm/s velocity errors that decide the perch.
      delta_scale: [0.05, 0.5, 0.05, 0.5, 1.0, 10.0, 150.0]
      # Step as a fraction of the stability bound: eq. 59 holds (weighted norm) for 0 < kappa_gain < 2.
      kappa_gain: 1.0
      # Zero-phase Gaussian smoothing of the correction (sigma, s); symmetric PSD, so it keeps eq. 59.
      smoothing_s: 0.004
      # Discard rule (sec. 4.4, 5.6): update only from attempts started in a stable hover.
      start_x_min_m: -0.01        # -1 cm <= X <= 1 cm from the hover setpoint (sec. 5.6)
      start_x_max_m: 0.01
      start_s_tau_max: 3.0        # rad/s, weighted |S_tau_hat| (eq. 27); our choice, not in the paper
      start_speed_max_mps: 0.1    # our choice
      start_tilt_max_rad: 0.2     # our choice (~11 deg)
      min_duration_s: 0.1         # flights with less usable data carry no useful update (our choice)
