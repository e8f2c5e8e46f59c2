# Controller node parameters (bee_control): one group per core dataclass. Values are the
# paper's where it gives them (Chirarattananon, Ma, Wood: sec. 6.1 K_tau, lambda_1..3), else
# chosen and justified in the comment; physical values cite ../shared/robot-parameters.md (outside the repo)
# (P paper, C public RoboBee-lineage code, E estimate). Unknown keys are rejected.
controller:
  ros__parameters:
    # --- state estimator (sec. 5.1: filtered derivatives of 500 Hz mocap)
    estimator:
      sample_period_s: 0.002  # nominal motion-capture period (VICON 500 Hz, sec. 5.1) [s]
      position_bandwidth_radps: 50.0  # translational observer poles (4 repeated) at exp(-bw*T); acceleration error ~6 (w/bw)^2 (2.4 % at 1 Hz); noise gains per unit position noise at 50 rad/s: ~37 1/s (vel), ~1200 1/s^2 (acc) (100 1/s and 6900 1/s^2 at 100 rad/s) [rad/s]
      attitude_bandwidth_radps: 50.0  # attitude observer poles (4 repeated); rate noise ~38 1/s x attitude noise at 50 rad/s (0.04 rad/s per mrad) [rad/s]
      predict_to_query_time: true  # latency compensation: predict from the capture stamp to the query time
      max_stale_s: 0.1  # estimate invalid when the last accepted sample is older [s]
      position_gate_m: 0.005  # innovation gate on position at the nominal period [m]
      gate_accel_mps2: 30.0  # gate growth 0.5*a*gap^2 for unmodelled acceleration [m/s^2]
      attitude_gate_rad: 0.2  # innovation gate on the attitude residual angle [rad]
      gate_angular_accel_radps2: 3000.0  # attitude gate growth 0.5*alpha*gap^2 [rad/s^2]
      max_consecutive_rejects: 10  # after this many rejections in a row, re-acquire
      warmup_samples: 25  # accepted samples before valid
      max_quat_norm_error: 0.1  # reject quaternions with | |q| - 1 | above this
      max_gap_s: 0.2  # a gap longer than this restarts the filter (warm-up again) [s]
    # --- single-loop adaptive tracking controller (sec. 3, eq. 5-42)
    tracking:
      mass_kg: 0.0001  # nominal mass: 100 mg perching robot with shims (sec. 5.5) [kg]
      inertia_kgm2: [2.0e-09, 2.0e-09, 6.0e-10]  # J_i, J_j, J_k of the shimmed robot (robot-parameters.md, E) [kg m^2]
      gravity_mps2: 9.81  # g [m/s^2]
      gamma_per_s: 150.0  # thrust constant (eq. 4); nominal 100, the true envelope lag is ~6-7 ms so ~150 [1/s]
      k_gamma_per_s: 80.0  # K_Gamma (eq. 11): S_Gamma decays in 12.5 ms, ~2x slower than the thrust lag, 4x faster than the altitude poles [1/s]
      big_lambda_1_per_s: 40.0  # Lambda_1 (eq. 8): altitude double pole at 20 rad/s (at 10 rad/s the figure-9 Z error was 3x the baseline's) [1/s]
      big_lambda_2_per_s2: 400.0  # Lambda_2 (eq. 8) [1/s^2]
      lambda_1_per_s: 8.5  # lambda_1 (eq. 13, sec. 6.1) [1/s]
      lambda_2_per_s2: 200.0  # lambda_2 (eq. 13, sec. 6.1) [1/s^2]
      lambda_3_per_s3: 1150.0  # lambda_3 (eq. 13, sec. 6.1) [1/s^3]
      k_tau_kgm2ps: [7.0e-08, 7.0e-08, 2.0e-08]  # K_tau (eq. 30): 70e-9 (sec. 6.1) on pitch/roll; yaw scaled to J_k for the same 35 1/s rate decay [kg m^2/s]
      upsilon: [0.003, 0.01, 0.01]  # Upsilon (eq. 39), adaptive gain for [T_o, eps_i, eps_j]
      psi: [7.0e-08, 7.0e-08, 2.0e-08]  # Psi (eq. 38): Psi/K_tau = 1 1/s torque-offset adaptation, 6x below the slowest lateral pole [N m s / rad]
      delta: [700.0, 100.0, 100.0]  # Delta (eq. 39): predictor rates Upsilon*Delta = 2.1, 1, 1 1/s
      alpha_per_s: 20.0  # f_alpha corner of the predictor (eq. 34), well below the 50 rad/s estimator bandwidth, above the adaptation rates [1/s]
      predictor_warmup_s: 0.25  # predictor term off until the f_alpha^2 filters, started from a steady-state guess, have settled (5/alpha) [s]
      t_o_bounds_mps2: [-4.0, 4.0]  # projection bounds of T_o_hat [m/s^2]
      eps_bound_rad: 0.3  # projection bound |eps_hat| (sec. 6.1 ~0.2) [rad]
      tau_o_bound_n_m: [2.0e-06, 2.0e-06, 1.0e-06]  # projection bound |tau_o_hat| (offsets ~1 uNm, sec. 6.1) [N m]
      gamma_min_mps2: 2.0  # floor of the measured Gamma [m/s^2]
      r33_min: 0.2  # floor of R33 (and of R33+eps terms) in eq. 23
      thrust_max_mps2: 18.0  # max commanded normalised thrust (~1.8 g, sec. 2.1 / C) [m/s^2]
      torque_max_n_m: [1.0e-06, 1.0e-06, 5.0e-07]  # per-axis torque limit (~1 uNm, sec. 6.1) [N m]
      exact_thrust_inverse: true  # eq. 23 with the exact inverse; False: eq. 24
      gamma_dot_terms: true  # keep the Gamma_dot terms of eq. 26-30
      gamma_measurement: "projection"  # 'projection' (r_ddot-g).k or 'norm'
      yaw_accel_from_estimate: true  # omega_k_dot from the estimator, else model
      heading_control: false  # eq. 42 heading term
      lambda_h_per_s: 2.0  # lambda_h (eq. 42) [1/s]
      heading_rad: 0.0  # heading of I_h about K [rad]
      freeze_adaptation_on_saturation: true  # hold the estimates while thrust or torque saturate (anti wind-up)
      max_dt_s: 0.01  # longer steps are integrated as this long [s]
    # --- baseline: cascaded adaptive controller of figure 4 (Chirarattananon 2014a)
    cascaded:
      mass_kg: 0.0001  # nominal mass (sec. 5.5) [kg]
      inertia_kgm2: [2.0e-09, 2.0e-09, 6.0e-10]  # J (E) [kg m^2]
      gravity_mps2: 9.81  # g [m/s^2]
      lateral_kp_per_s2: 30.0  # lateral PD: w_n 5.5 rad/s, zeta 0.8, 4.5x below the attitude loop (the cascade's time-scale assumption) [1/s^2]
      lateral_kd_per_s: 9.0  # lateral velocity gain [1/s]
      reference_feedforward: true  # use the reference velocity and acceleration (never jerk or snap)
      max_tilt_rad: 0.8  # limit of the attitude setpoint tilt [rad]
      attitude_kp_per_s2: 625.0  # attitude PD: w_n 25 rad/s, zeta 0.7 [1/s^2]
      attitude_kd_per_s: 35.0  # rate damping; kd*J = 70e-9 = the K_tau of sec. 6.1 [1/s]
      yaw_kd_per_s: 33.0  # yaw-rate damping [1/s]
      altitude_lambda_per_s: 10.0  # S_z = e_dot + lambda e [1/s]
      altitude_k_per_s: 10.0  # S_z decay rate [1/s]
      psi_torque: [7.0e-08, 7.0e-08, 2.0e-08]  # torque-offset adaptation (1 1/s, as the single loop) [N m s / rad]
      psi_thrust: 20.0  # thrust-offset adaptation (2 1/s) [1/s]
      t_o_bounds_mps2: [-4.0, 4.0]  # bounds of T_o_hat [m/s^2]
      tau_o_bound_n_m: [2.0e-06, 2.0e-06, 1.0e-06]  # bounds of |tau_o_hat| [N m]
      r33_min: 0.2  # floor of R33 in the altitude law
      thrust_max_mps2: 18.0  # max normalised thrust [m/s^2]
      torque_max_n_m: [1.0e-06, 1.0e-06, 5.0e-07]  # torque limits [N m]
      max_dt_s: 0.01  # longer steps are integrated as this long [s]
    # --- flight manager: modes, hover gate (sec. 4.4/5.6), aborts
    modes:
      hover_gate_x_m: 0.01  # perch may start when |X - X_sp| <= this (sec. 5.6: 1 cm) [m]
      hover_gate_radius_m: 0.03  # ... and the 3-D distance to the setpoint <= this [m]
      s_tau_gate_radps: 2.5  # ... and the weighted norm of S_tau_hat <= this (sec. 4.4); mocap noise alone gives ~1.1 median, 1.8 p90 [rad/s]
                             # ./bee perch raises it per robot from its trimming flights (campaign.yaml hover_gate), never lowers it
      s_tau_weights: [1.0, 1.0, 0.2]  # weights of sqrt(sum w_i S_i^2); yaw (S_3 = w_k) weighs less because yaw is only damped
      hover_dwell_s: 0.3  # the gate must hold this long [s]
      abort_stale_s: 0.1  # abort when mocap is older than this [s]
      tilt_limit_rad: 1.0  # abort beyond this tilt (angle of k from K) in hover/trajectory [rad]
      perch_tilt_limit_rad: 2.0  # tilt limit while flying the perching reference [rad]
      perch_xi_per_s: 0.0  # lateral damping in the eq. 63 shift (0 = the paper's form) [1/s]
      perch_end_mode: "idle"  # mode after the perching reference ends: 'idle' (stop flapping: on the wall or failed) or 'hover'
      keep_estimates_after_abort: true  # carry the estimates of an aborted flight into the next (sec. 5.6: estimates kept across attempts)
      open_loop_duration_s: 0.15  # open-loop trimming flight (sec. 5.2: 'short, unstable open-loop flights < 0.4 s') [s]
      open_loop_thrust_factor: 1.05  # its thrust as a multiple of m g (climbs slowly; lift lag ~ a few wingbeats)
    node:
      controller_type: single_loop     # single_loop (section 3) | cascaded (figure 4 baseline)
      trim_file: ""                    # set per campaign by ./bee (runs/<campaign>/trim_estimates.yaml)
      # Open-loop trimming result (sec. 5.2, 6.1): within 0.2-0.3 uNm of the true offsets of the
      # default simulated robot (robot.yaml: tau_o ~ (-0.30, -0.37, -0.11) uNm); closed-loop
      # trimming flights take it the rest of the way (figure 16).
      initial_t_o_mps2: 0.0
      initial_eps: [0.0, 0.0]
      initial_tau_o_n_m: [-0.10e-6, -0.17e-6, -0.11e-6]
      perch_origin_m: [-0.010, 0.0, 0.08]   # sec. 5.6: the reference starts 1.0 cm behind the hover setpoint
      figure9_waypoints_m: [0.0, 0.0, 0.0, 0.03, 0.0, 0.02, 0.05, 0.0, 0.0]
      figure9_duration_s: 1.5
      frame_id: world
