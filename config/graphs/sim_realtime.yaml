graph: sim_realtime
description: >
  The simulated flight graph on the wall clock: plant simulator integrating at 10 kHz in real time
  (no /clock), mocap emulator delivering at capture + latency, the controller's 10 kHz loop in its
  own thread, the drive mapper with its watchdog, flight recorder and ILC server; each its own
  process, all on the system clock (use_sim_time false). Same parameter files as sim_lockstep.yaml
  plus the real-time switches; rt.* are the wall-clock loop settings (bee_common.realtime).
nodes:
  - name: plant_simulator
    package: bee_sim
    executable: plant_simulator_node
    params: [config/robot.yaml, config/sim.yaml]
    # the simulator integrates every step that has passed at each wake-up (rt.spin_s 0, the default:
    # busy-waiting buys no physics); hold_until_drive: each flight starts with the robot on its stand
    # until the drive comes on, as on the bench (without it the robot falls while the controller's
    # first poses and blocks are still on their way: 8 cm of free fall take 0.13 s)
    # SCHED_FIFO (all four chain nodes; refused without CAP_SYS_NICE / an rtprio limit: the node says so
    # in its log and runs normally): on 2 shared cores only FIFO keeps the chain's wake-ups on time
    # (docs/performance.md); the simulator lowest, since it plays the drive by arrival stamps and its own
    # lateness delays only the truth and the mocap
    set: {sim.realtime: true, sim.hold_until_drive: true, rt.fifo_priority: 46}
  - name: mocap_emulator
    package: bee_sim
    executable: mocap_emulator_node
    params: [config/mocap.yaml]
    set: {emulator.realtime: true, emulator.rt_fifo_priority: 47}
  - name: controller
    package: bee_control
    executable: controller_node
    params: [config/controller.yaml]
    set: {node.realtime: true, rt.fifo_priority: 50}
  - name: drive_mapper
    package: bee_control
    executable: drive_mapper_node
    params: [config/mapper.yaml]
    set: {node.realtime: true, node.rt_fifo_priority: 48}
  - name: flight_recorder
    package: bee_record
    executable: flight_recorder_node
    params: [config/recorder.yaml]
    nice: 10                     # off the flight chain: yields the cores to it under load (buffers meanwhile)
    # the controller streams blocks between flights, so the graph is never quiet: close 0.3 s after stop
    set: {use_sim_time: false, recorder.close_after_s: 0.3, recorder.require_publishers: "/bee/sim/tick,/bee/mocap/pose,/bee/control/wrench,/bee/control/state,/bee/drive,/bee/truth/odom"}
  - name: ilc_server
    package: bee_ilc
    executable: ilc_server_node
    params: [config/ilc.yaml]
    nice: 10                     # works between flights
  - name: foxglove_bridge        # optional: watch the flight live in Foxglove (--enable foxglove_bridge)
    package: bee_tools
    executable: foxglove_bridge_node
    params: [config/foxglove.yaml]
    nice: 15                     # watching must never slow the flight
    required: false
    enabled: false
