# ./bee preflight thresholds (bee_tools.preflight.PreflightParams; `--set key=value` overrides one).
# Every check is PASS/FAIL against these; a check that could not be made (nothing heard) is a FAIL.
preflight:
  ros__parameters:
    preflight:
      listen_s: 3.0                  # listen this long (the nodes publish /diagnostics at 1 Hz)
      mocap_topic: /bee/mocap/pose
      mocap_rate_min_hz: 450.0       # P: 500 Hz VICON (sec. 5.1); the bridge warns outside the same band
      mocap_rate_max_hz: 550.0
      mocap_stale_max_s: 0.02        # latest capture stamp at most 10 frames old (latency 2 ms + transport)
      controller_node: controller
      controller_rate_min_hz: 9500.0 # P: the 10 kHz loop (sec. 5.1); 5 % slack
      mapper_node: drive_mapper
      watchdog_timeout_max_s: 0.01   # E: the drive must be cut within 10 ms of a silent controller (default 5 ms)
      drive_topic: /bee/drive
      drive_idle_max_v: 1.0e-3       # before a flight the drive is at its zero: mid-rail (mapper.v_mid_v) exactly
      records_root: runs/flights     # = flight_recorder recorder.root in config/recorder.yaml
      records_min_free_mb: 1000.0    # E: a 10 s flight record is ~10-30 MB; room for a campaign of ~30 attempts
