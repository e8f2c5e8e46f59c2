graph: sim_lockstep
description: >
  The simulated flight graph in lockstep sim time: plant simulator (clock owner), mocap emulator,
  adaptive tracking controller, drive mapper, flight recorder and ILC server, each its own process.
nodes:
  - name: plant_simulator
    package: bee_sim
    executable: plant_simulator_node
    fifo: 10                     # the chain SCHED_FIFO: its 4 serial hops per window never wait for
                                 # other processes (docs/performance.md); refused: normal scheduling
    params: [config/robot.yaml, config/sim.yaml]
  - name: mocap_emulator
    package: bee_sim
    executable: mocap_emulator_node
    fifo: 10
    params: [config/mocap.yaml]
    set: {use_sim_time: true}
  - name: controller
    package: bee_control
    executable: controller_node
    fifo: 10
    params: [config/controller.yaml]
    set: {use_sim_time: true}
  - name: drive_mapper
    package: bee_control
    executable: drive_mapper_node
    fifo: 10
    params: [config/mapper.yaml]
    set: {use_sim_time: true}
  - name: flight_recorder
    package: bee_record
    executable: flight_recorder_node
    fifo: 5                      # the simulator waits for it when it lags (lockstep backpressure): below the chain
    params: [config/recorder.yaml]
    # a record starts once every stream of the graph has reached the recorder (else it misses their first messages)
    set: {recorder.require_publishers: "/bee/sim/tick,/bee/sim/mocap_sync,/bee/mocap/pose,/bee/control/wrench,/bee/control/state,/bee/drive,/bee/truth/odom"}
  - name: ilc_server
    package: bee_ilc
    executable: ilc_server_node
    params: [config/ilc.yaml]
    set: {use_sim_time: true}
  - name: foxglove_bridge        # optional: watch the flight live in Foxglove (--enable foxglove_bridge)
    package: bee_tools
    executable: foxglove_bridge_node
    params: [config/foxglove.yaml]
    required: false
    enabled: false
