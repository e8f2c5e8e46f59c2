# Mocap bridge (bee_control mocap_bridge_node): motion-capture server -> /bee/mocap/pose.
# Poses as the mocap emulator publishes them: stamp = capture time = arrival - system_latency_s
# (system clock), metres, quaternion xyzw, frame id below.  `mocap_bridge_node --help` lists all.
mocap_bridge:
  ros__parameters:
    use_sim_time: false            # must stay false: stamps come from the system clock
    bridge:
      type: vicon                  # vicon | optitrack | qualisys | vrpn | mock
      hostname: 192.168.1.100      # EDIT: the PC running VICON Tracker / Nexus (DataStream server)
      port: 0                      # 0 = library default (VICON DataStream 801)
      subject: bee                 # VICON subject (rigid body) of the robot, 4 markers (sec. 5.1)
      frame_id: world
      # Capture -> arrival here.  E: 2 ms, as the emulator.  Measure it: VICON Tracker's status
      # panel shows the system latency for the camera rate in use; for the whole chain, blink an LED
      # in the volume from this host (or scope the camera sync output against a GPIO toggled on
      # pose arrival) and take the delay to its appearance in the recorded poses.
      system_latency_s: 2.0e-3
      rate_min_hz: 450.0           # P: 500 Hz VICON (sec. 5.1); warn outside the band
      rate_max_hz: 550.0
      stats_window_s: 1.0
      stale_warn_s: 0.02           # 10 frames without a pose -> diagnostics WARN
      frame_timeout_s: 0.5         # no frame at all -> server lost: kill the reader, reconnect
      connect_timeout_s: 5.0       # start-up: no first frame within this -> exit 3 naming host:port
      backoff_initial_s: 0.5       # reconnect delays 0.5, 1, 2, 4, 8, 10, 10 ... s
      backoff_max_s: 10.0
      # mock only (type: mock): fixed bodies 'name(x,y,z,qw,qx,qy,qz);...' at mock_frequency_hz
      rigid_bodies: "bee(0.0,0.0,0.1,1.0,0.0,0.0,0.0)"
      mock_frequency_hz: 100
