# Foxglove bridge (bee_tools foxglove_bridge_node): the graph's topics over Foxglove's WebSocket protocol.
# Enable it in a graph with `./bee up <graph> --enable foxglove_bridge`; `foxglove_bridge_node --help` lists all.
foxglove_bridge:
  ros__parameters:
    bridge:
      host: 127.0.0.1          # 0.0.0.0 to watch from another machine on the lab network
      port: 8765               # Foxglove's default
      topics: ""               # empty: every topic on the graph
      exclude: /rosout,/parameter_events
      max_rate_hz: 200.0       # per topic to clients: /bee/drive (10 kHz blocks) and /bee/control/state (500 Hz) thinned
      discovery_period_s: 1.0
