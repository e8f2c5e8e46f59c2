# The experiments of ./bee perch | hover | track | trim (bee_experiments.experiments.CampaignParams).
# Override any value with --set campaign.<key>=<value>.
campaign:
  ros__parameters:
    campaign:
      hover_setpoint_m: [0.0, 0.0, 0.08]   # sec. 5.6: hover setpoint at X = 0 (8 cm above the floor)
      wall_x_m: 0.104                      # sec. 5.6: wall at 10.4 cm (must match robot.yaml wall.x_m)
      start_scatter_m: 0.003               # seeded start scatter (the hover gate then waits, sec. 4.4)
      open_loop_trim_flights: 3            # sec. 5.2: short open-loop flights first, each corrects tau_o_hat
      open_loop_flight_s: 0.4              # simulated time of one (0.15 s open loop, then it falls; < 0.4 s)
      min_torque_margin_n_m: 2.0e-7        # refuse before closed-loop trimming below this roll/pitch torque left at the
                                           # hover amplitude with the open-loop offsets cancelled (bee_control.authority;
                                           # sec. 6.1: hover needs < +-0.3 uNm; measured: docs/robots.md)
      perch_min_need_share: 0.75           # refuse the perch (not the hover) after trimming when the drive gives less than
                                           # this share of the pitch torque the reference's approach needs (J theta_ddot +
                                           # wing drag moment) at some sample (bee_control.authority; 0: never; measured:
                                           # docs/robots.md, perching builds >= 0.85, falling short <= 0.60)
      trim_flights_max: 4                  # figure 16 used 9 flights (> 30 s); the sim settles sooner
      trim_flights_min: 2
      trim_flight_s: 3.0
      trim_settled_n_m: 2.0e-8             # settled: roll/pitch tau_o_hat moved < 0.02 uNm in a flight
      reference_path: config/perch_reference.npz
      attempt_timeout_s: 5.0
      linger_s: 0.3                        # a perch must still hold 0.3 s after attaching
      max_iterations: 8                    # sec. 5.6: perched at iteration 8
      attempts_per_iteration: 3
      perches_required: 1
      repair_before_iteration: -1          # N >= 0: repair the robot (sec. 5.6: robot.repair_* redraw the true
                                           # actuator errors) before iteration N and re-trim; -1 = never
      hover_flight_s: 10.0                 # ./bee hover (figure 8)
      hover_flights: 1
      rms_from_s: 2.0
      track_flights: 5                     # sec. 5.3: five flights per controller
      track_hover_s: 1.0
      controllers: single_loop,cascaded
    # ./bee perch: the hover gate's |S_tau_hat| threshold derived from the robot's own trimming flights
    # (bee_control.hover_gate.HoverGateRuleParams; docs/robots.md "The hover gate"). Override with
    # --set hover_gate.<key>=<value>. The threshold never goes below controller.yaml modes.s_tau_gate_radps.
    hover_gate:
      enabled: true                  # false: every attempt flies the configured threshold
      flights: 2                     # the last two trimming flights that held the hover (estimates settled)
      settle_s: 1.0                  # from 1 s after a flight's start (its transient excluded) [s]
      keep_fraction: 0.1             # keep the configured threshold while it would have held at >= 10 % of their
                                     # settled samples (it opens; a looser gate starts from a less settled hover)
      open_fraction: 0.25            # else the threshold at which it would have held at 25 % of them
      max_radps: 6.0                 # never above this [rad/s]
      min_samples: 100               # fewer dwell maxima (2-ms samples): keep the configured threshold
    # ./bee perch --live (bee_experiments.live.LiveParams): the waits and windows of a campaign against a
    # running graph. Override with --set live.<key>=<value>. Wall time: waits for the graph and the bench;
    # capture time: on the motion capture's stamps (the robot's clock).
    live:
      connect_timeout_s: 90.0        # wall: the graph's services and a /bee/mocap/pose publisher appear
      first_pose_timeout_s: 30.0     # wall: first pose of a flight after the controller took its mode
      stale_pose_s: 2.0              # wall: no new pose this long = the pose stream stopped, flight over
      settle_s: 1.0                  # capture: after the flight ended, wait this long at most for rest
      rest_s: 0.1                    # capture: still this long = at rest (ends the wait; 'perched' needs it)
      tracking_lost_s: 0.1           # capture: stream ended this long before the flight, not at rest: aborted
      max_flight_wall_s: 600.0       # wall: one flight at most, whatever happens
      service_timeout_s: 30.0        # wall: controller accepts a mode, recorder opens / closes a record
      idle_timeout_s: 10.0           # wall: controller accepts 'idle' (the mapper watchdog ramps down anyway)
      hook_timeout_s: 120.0          # wall: the --operator-hook command
      ilc_timeout_s: 120.0           # wall: the ILC server answers compute_feedforward
      feedforward_timeout_s: 30.0    # wall: the new estimate arrives on /bee/ilc/feedforward
