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
    # rt.spin_s 0: the simulator integrates every step that has passed at each wake-up, so busy-waiting
    # for exact deadlines buys no physics and takes CPU the rest of the graph needs (bench_realtime.py)
    set: {sim.realtime: true, rt.spin_s: 0.0}
  - name: mocap_emulator
    package: bee_sim
    executable: mocap_emulator_node
    params: [config/mocap.yaml]
    set: {emulator.realtime: true}
  - name: controller
    package: bee_control
    executable: controller_node
    params: [config/controller.yaml]
    set: {node.realtime: true}
  - name: drive_mapper
    package: bee_control
    executable: drive_mapper_node
    params: [config/mapper.yaml]
    set: {node.realtime: true}
  - name: flight_recorder
    package: bee_record
    executable: flight_recorder_node
    params: [config/recorder.yaml]
    set: {use_sim_time: false}
  - name: ilc_server
    package: bee_ilc
    executable: ilc_server_node
    params: [config/ilc.yaml]
  - name: foxglove_bridge        # optional: watch the flight live in Foxglove (--enable foxglove_bridge)
    package: bee_tools
    executable: foxglove_bridge_node
    params: [config/foxglove.yaml]
    required: false
    enabled: false
