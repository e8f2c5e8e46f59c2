flight_recorder:
  ros__parameters:
    use_sim_time: true
    recorder:
      root: runs/flights
      compression: zstd
      flush_period_s: 0.25       # a killed recorder loses at most this much (log time)
      quiet_s: 0.15
      auto_from_events: false
