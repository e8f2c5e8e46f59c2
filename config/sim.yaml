# Plant simulator node: simulation settings (the robot itself is in robot.yaml).
plant_simulator:
  ros__parameters:
    use_sim_time: false          # the simulator is the clock (it publishes /clock)
    sim:
      dt_s: 1.0e-4               # 10 kHz integration = drive sample period (sec. 5.1)
      window_steps: 40           # lockstep window 4 ms: at most mocap latency + period (2 + 2 ms); a multiple of
                                 # truth_period_steps. Same flight as 20 (2 ms) with half the DDS hops per second
      truth_period_steps: 20     # true pose sampled every 2 ms for the mocap emulator (its 500 Hz capture grid)
      seed: 0
      clock_period_s: 0.05         # /clock every 50 ms of sim time: nodes with use_sim_time only stamp
                                   # diagnostics with it (flight data is stamped from the messages)
      stall_timeout_s: 10.0
      body_frame: bee/base_link
      world_frame: world
      hold_until_drive: false        # true (config/graphs/sim_rehearsal.yaml): each flight starts with the robot held
                                     # on its stand until the drive leaves mid-rail (hardware-like rehearsal)
      hold_drive_v: 1.0              # ... by more than this; duration_s runs from then on
      hold_timeout_s: 60.0           # a robot held this long without a drive ends its flight
      max_real_time_factor: 0.0      # lockstep: sim time at most this x the wall clock in a flight (0 = no cap;
                                     # config/graphs/sim_rehearsal.yaml: 1, a rehearsal as long as the real flight)
      drift_between_flights: false   # true: random walk of the true actuator errors before each flight
                                     # but the first (robot.drift_*, sec. 5.6 hinge fatigue); seeded per flight
