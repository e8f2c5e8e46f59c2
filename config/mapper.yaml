# Drive-signal mapper node parameters (bee_control): group `mapper` = MapperParams, the
# mapper's NOMINAL actuator calibration (field-for-field the simulator's ActuatorCalibration
# defaults) plus the drive limits and the open-loop trims. Sources: robot-parameters.md
# (P paper, C public RoboBee-lineage code, E estimate). Unknown keys are rejected.
drive_mapper:
  ros__parameters:
    # --- nominal calibration, limits, trims
    mapper:
      v_mid_v: 150.0  # mid-rail, zero of the drive (P: 300 V rail) [V]
      v_rail_v: 300.0  # rail voltage (P: sec. 2.1) [V]
      carrier_hz: 120.0  # flapping frequency (P: 120 Hz) [Hz]
      gain_rad_per_v: [0.0028, 0.0028]  # static stroke gain (E) [rad/V]
      resonance_hz: [120.0, 120.0]  # wing resonance (P) [Hz]
      damping_ratio: [0.2, 0.2]  # damping ratio (C: ~0.2)
      lag_s: [0.0, 0.0]  # first-order piezo lag (E) [s]
      stroke_offset_rad: [0.0, 0.0]  # mean-stroke offset (E) [rad]
      drag_asymmetry: [0.0, 0.0]  # half-stroke drag asymmetry (E)
      lift_coeff_ns2: 2.661e-09  # k_L (E: T/W 1.7 at 100 mg) [N s^2]
      drag_coeff_ns2: 2.5e-09  # k_D (E) [N s^2]
      r_cp_m: 0.009  # spanwise centre of pressure (E) [m]
      h_w_m: 0.01  # centre of pressure above the CoM (C/E) [m]
      thrust_misalignment_rad: [0.0, 0.0]  # (eps_i, eps_j) (E) [rad]
      carrier_phase0_rad: 0.0  # phase at t = 0 [rad]
      max_amplitude_v: 150.0  # largest drive amplitude [V]
      max_bias_v: 40.0  # largest |bias| (pitch) [V]
      max_split: 0.6  # largest |split| (yaw)
      slew_limit_v_per_sample: 30.0  # largest voltage step per sample; the 150 V carrier itself moves 11.3 V per 100 us sample [V]
      ramp_down_rate_vps: 3000.0  # watchdog ramp of amplitude and bias (150 V in 50 ms) [V/s]
      trim_torque_n_m: [0.0, 0.0, 0.0]  # open-loop trim added to the commanded torques [N m]
      trim_amp_diff_v: 0.0  # open-loop trim: + on A_left, - on A_right after the inverse [V]
      trim_bias_v: 0.0  # open-loop trim added to the bias [V]
      trim_split: 0.0  # open-loop trim added to the split
      solver_sweeps: 1  # Gauss-Seidel sweeps per sample; warm-started from the previous sample, one sweep settles a step command to 1e-8 relative within 2 samples
