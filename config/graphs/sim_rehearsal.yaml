graph: sim_rehearsal
description: >
  Rehearsal of the real robot's campaign (./bee perch --live): the lockstep simulated graph with the
  simulator in hardware-like mode (sim.hold_until_drive: each flight starts with the robot held on its
  stand until the controller switches the drive on). The live campaign uses no simulator service or
  event; the operator hook (python3 -m bee_sim.rehearsal_operator) puts the robot back on its stand
  between attempts, and the ILC server ignores the simulator's events in the records (its learning window
  ends at the campaign's mocap-derived contact, as on the real robot). On the real-time graph the same switch: ./bee up config/graphs/sim_realtime.yaml
  --set plant_simulator.sim.hold_until_drive=true. Paced to the wall clock (sim.max_real_time_factor 1): the
  live campaign's steps run on the wall clock, as on the real robot, and a flight takes its own duration
  (unpaced, with SCHED_FIFO at ~2x real time, a short flight ended before its record started). No SCHED_FIFO
  (unlike sim_lockstep.yaml): the live campaign, the process under test, runs at normal priority beside it, and
  with the chain at FIFO it was starved of its poses (hundreds per attempt lost, in CI on a slow host).
nodes:
  - name: plant_simulator
    package: bee_sim
    executable: plant_simulator_node
    params: [config/robot.yaml, config/sim.yaml]
    set: {sim.hold_until_drive: true, sim.max_real_time_factor: 1.0}
  - name: mocap_emulator
    package: bee_sim
    executable: mocap_emulator_node
    params: [config/mocap.yaml]
    set: {use_sim_time: true}
  - name: controller
    package: bee_control
    executable: controller_node
    params: [config/controller.yaml]
    set: {use_sim_time: true}
  - name: drive_mapper
    package: bee_control
    executable: drive_mapper_node
    params: [config/mapper.yaml]
    set: {use_sim_time: true}
  - name: flight_recorder
    package: bee_record
    executable: flight_recorder_node
    params: [config/recorder.yaml]
    # a record starts once every stream of the graph has reached the recorder (else it misses their first messages)
    set: {recorder.require_publishers: "/bee/sim/tick,/bee/sim/mocap_sync,/bee/mocap/pose,/bee/control/wrench,/bee/control/state,/bee/drive,/bee/truth/odom"}
  - name: ilc_server
    package: bee_ilc
    executable: ilc_server_node
    params: [config/ilc.yaml]
    # as on the real robot: the learning window ends at the campaign's mocap contact, not the simulator's
    set: {use_sim_time: true, server.ignored_event_sources: plant_simulator}
