graph: hardware
description: >
  The real robot on the wall clock: mocap bridge (poses of the flying robot), adaptive tracking
  controller, drive mapper (with its watchdog) and flight recorder, each its own process.  Before
  flying, set bridge.hostname in config/mocap_bridge.yaml and check its rate on /diagnostics.
nodes:
  - name: mocap_bridge
    package: bee_control
    executable: mocap_bridge_node
    params: [config/mocap_bridge.yaml]
  - name: controller
    package: bee_control
    executable: controller_node
    params: [config/controller.yaml]
    # SCHED_FIFO for the chain to the amplifier (needs CAP_SYS_NICE or an rtprio limit for the user,
    # e.g. /etc/security/limits.conf; refused: the node says so in its log and runs normally)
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
    set: {use_sim_time: false, recorder.require_publishers: "/bee/mocap/pose,/bee/control/wrench,/bee/control/state,/bee/drive"}
  - name: ilc_server
    package: bee_ilc
    executable: ilc_server_node
    params: [config/ilc.yaml]
    nice: 10                     # works between flights
    # ComputeFeedforward between attempts (./bee perch --live); reads records under runs/flights
    set: {use_sim_time: false}
  - name: foxglove_bridge        # optional: watch the flight live in Foxglove (--enable foxglove_bridge)
    package: bee_tools
    executable: foxglove_bridge_node
    params: [config/foxglove.yaml]
    nice: 15                     # watching must never slow the flight
    required: false
    enabled: false
