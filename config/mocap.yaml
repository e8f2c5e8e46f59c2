# Mocap emulator (bee_sim.mocap_emulator.MocapParams, group "mocap"; node group "emulator").
# P = paper, E = our estimate. Quaternions are delivered sign-continuous (hemisphere of the
# previous sample; the first of a flight with w >= 0).
mocap_emulator:
  ros__parameters:
    mocap:
      period_s: 2.0e-3                    # P: VICON at 500 Hz (sec. 5.1)
      latency_s: 2.0e-3                   # E: capture -> delivery (camera exposure, processing, bridge)
      unmodelled_latency_s: 0.0           # E: all of it is in the stamps (config/robots/paper.yaml: not all)
      position_noise_m: 1.5e-4            # E: sub-mm VICON noise in a 0.3 m volume (sec. 5.1)
      orientation_noise_rad: 5.0e-3       # E: 4 markers on a ~3 cm span
      dropout_prob: 0.01                  # E: long-run fraction of occluded frames
      dropout_burst_frames: 3.0           # E: mean occlusion burst length
      near_wall_distance_m: 0.015         # E: within 1.5 cm of the wall counts as near it
      near_wall_loss_prob: 0.2            # E: tracking losses at the wall (fig. 14 "jumps ... losses in motion tracking")
      outlier_prob: 1.0e-3                # E: rare marker swaps / ghost reconstructions
      outlier_size_m: 0.01                # E: size of an outlier jump
    emulator:
      frame_id: world
      wall_x_m: 0.104                     # P: wall plane (sec. 5.6), same as robot.yaml wall.x_m
