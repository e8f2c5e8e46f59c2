# Plant simulator node: simulation settings (the robot itself is in robot.yaml).
plant_simulator:
  ros__parameters:
    use_sim_time: false          # the simulator is the clock (it publishes /clock)
    sim:
      dt_s: 1.0e-4               # 10 kHz integration = drive sample period (sec. 5.1)
      window_steps: 20           # lockstep window 2 ms = one mocap period; must be <= mocap latency + period
      seed: 0
      stall_timeout_s: 10.0
      body_frame: bee/base_link
      world_frame: world
