# Lockstep window start, from the plant simulator. The graph answers each tick with one WrenchBlock
# and one DriveSignal covering [stamp, stamp + steps * dt_s).
# The mocap emulator captures from truth_stamps / truth_poses: the true pose on the simulator's
# truth grid (sim.truth_period_steps, default 2 ms) at every instant since the previous tick, up to
# and including stamp. A window may therefore span several mocap periods (window <= latency + period).
# Real time: one tick per truth period, the capture instant is stamp (true_pose).

std_msgs/Header header           # stamp = window start (sim time)
uint64 window                    # window index since the simulator started
uint32 steps                     # samples in this window
float64 dt_s                     # sample period [s]
string flight_id
uint64 flight_seed               # seed of this flight (nodes with randomness reseed on a new flight_id)
geometry_msgs/Pose true_pose     # at stamp, world frame, quaternion xyzw
builtin_interfaces/Time[] truth_stamps   # truth-grid instants in (previous tick, stamp]; a flight's first tick: its start
geometry_msgs/Pose[] truth_poses         # true pose at each of truth_stamps (world frame)
bool flying                      # false once the flight is over (perched, crashed, landed)
