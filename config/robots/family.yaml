# Spreads of the robot family (bee_sim.robot_family.FamilySpreads): one build per seed,
# `python -m bee_sim.robot_family --seed N --out FILE`, or `--robot-seed N` on ./bee and
# bench/perch_study.py. Normal draws around the base robot (config/robot.yaml). E = our estimate,
# P = the paper, R = shared/robot-parameters.md.
family:
  spreads:
    mass_frac: 0.04                # E: +-4 mg of glue, shims and wire stubs on 100 mg
    inertia_frac: 0.08             # E: shim placement (R: the shimmed inertia is itself E)
    drag_frac: 0.15                # R: xi 2.0-2.5 1/s between the 80 mg and 100 mg robots
    gain_error_frac: 0.04          # E: actuator-to-actuator gain (P sec. 6.1: offsets "vary widely between prototypes")
    resonance_error_hz: 1.5        # E: +-1.5 Hz of the 120 Hz resonance (P sec. 5.2: amplitudes characterised at several frequencies)
    damping_ratio_error: 0.02      # E: zeta 0.2 +- 0.02 (R: ~0.2) -> gamma +-10 %
    lag_error_s: 1.0e-4            # E: piezo/amplifier lag spread around the base's 0.15 ms
    stroke_offset_error_rad: 0.015 # E: mean-stroke offset (~1 deg) -> pitch offsets of a few 0.1 uNm
    drag_asymmetry_error: 0.015    # E: yaw offsets ~0.1 uNm
    lift_coeff_error_frac: 0.05    # E: +-5 % lift (wing membrane, hinge stiffness)
    thrust_misalignment_rad: 0.04  # P: eps ~0.1-0.2 rad discussed (sec. 3.3, 6.1); E: 0.04 rad spread per axis
                                   #    -> offsets eps m g h_w ~0.4 uNm typical, tails near the ~1 uNm maximum (sec. 6.1)
    torque_noise_frac: 0.3         # E
