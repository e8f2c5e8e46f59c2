# The PAPER robot: a build as hard to fly as the one of Chirarattananon, Ma & Wood (sec. 5-6), for
# ./bee ... --robot config/robots/paper.yaml and bench/perch_study.py --robot config/robots/paper.yaml.
# Fields not listed take RobotParams' defaults = config/robot.yaml's values. Where each number comes
# from: P = paper (section), R = shared/robot-parameters.md row, E = our estimate, F = "chosen to
# reproduce" the figure named (calibrated in-process with bench/perch_study.py --study trim, see
# docs/robots.md for the measured numbers).
# The stack (controller.yaml, mapper.yaml, ilc.yaml) is NOT changed: its model constants are wrong for
# this robot by the amounts below, as the paper's were (sec. 6.1 "unmodeled ... latency, wire tether").
plant_simulator:
  ros__parameters:
    robot:
      mass_kg: 1.04e-4                    # E: 100 mg nominal (P sec. 5.5) + 4 % (glue, wire stubs); the controller assumes 100 mg
      inertia_kgm2: [2.3e-9, 2.2e-9, 0.55e-9]  # E: +15 % over the controller's 2.0/2.0/0.6e-9 (R: shim estimate is E, ~2e-9)
      drag_coeff_nspm: 2.6e-4             # E: b_w +30 % over R's 2.0e-4 -> true xi = 2.5 1/s vs the ILC model's 2.0 (R: xi 2.0-2.5)
      rot_damping_n_m_s: [0.0, 0.0, 1.6e-8] # R: as the default robot
      # ---- wire tether (P sec. 2.1: four 51-gauge copper wires; sec. 5.1: "not taken into consideration")
      # 4 x 0.0254 mm copper = 1.8e-5 kg/m; a ~20 cm slack loop weighs ~3.6 mg: pendulum stiffness
      # m_w g / L ~ 2e-4 N/m (E); damping ~10 % of the wing drag (E); wires leave the top of the body
      # towards an anchor above and behind the arena (E).
      tether_stiffness_npm: 2.0e-4
      tether_damping_nspm: 2.0e-5
      tether_anchor_m: [-0.05, 0.02, 0.25]
      tether_attach_m: [0.0, 0.0, 6.0e-3]
      # ---- unsteady aerodynamics (sec. 2.2 "treated as disturbances", 6.1): band-limited random wrench,
      # one-sided PSD 4 s^2 tau / (1 + (2 pi f tau)^2), corner 1/(2 pi tau) (bee_sim.disturbance)
      torque_noise_n_m: [6.0e-8, 6.0e-8, 8.0e-8]   # F: hover RMS just below 1 cm (sec. 4.4, 5.2, 5.3); 8e-8 gave 0.9 cm but crashed 2 of 3 10-s hovers, 1.2e-7 1.4 cm
      torque_noise_tau_s: 0.1                     # F: corner 1.6 Hz (wake / tether wander: slow next to 120 Hz)
      force_noise_n: [2.0e-5, 2.0e-5, 2.0e-5]     # F: 2 % of the weight per axis
      # ---- actuation: the true calibration's errors (the stack's mapper keeps the nominal one)
      gain_error_frac: [0.08, -0.03]      # E: per-wing gain mismatch -> roll offset (P sec. 6.1: offsets "similar to" the 1 uNm maximum)
      resonance_error_hz: [-1.5, 1.0]     # E
      damping_ratio_error: [-0.02, -0.02] # E: true zeta 0.18 (amplitude re-calibrated) -> envelope time constant 7.4 ms, gamma ~135 1/s vs the controller's 150 (R: 50-170); -0.05 (gamma 115) crashed even noise-free
      lag_error_s: [2.5e-4, 2.0e-4]       # E: piezo/amplifier lag
      stroke_offset_error_rad: [0.035, 0.02]  # E: mean-stroke offsets -> pitch offset
      drag_asymmetry_error: [0.01, -0.005] # E: half the default robot's (yaw offset)
      lift_coeff_error_frac: -0.05        # E: as the default robot
      thrust_misalignment_error_rad: [0.05, -0.035]  # P: eps ~0.1-0.2 rad (sec. 3.3, 6.1); E: value (offsets eps m g h_w)
mocap_emulator:
  ros__parameters:
    mocap:
      latency_s: 3.0e-3                   # E: VICON + xPC target (sec. 5.1): 1.5 frames
      unmodelled_latency_s: 1.5e-3        # E: half of it is not in the stamps: the controller compensates 1.5 of 3 ms
