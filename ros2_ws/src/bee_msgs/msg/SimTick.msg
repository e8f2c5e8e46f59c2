# Lockstep window start, from the plant simulator: the true pose at the window start is the
# capture instant for the mocap emulator. The graph answers each tick with one WrenchBlock and
# one DriveSignal covering [stamp, stamp + steps * dt_s).

std_msgs/Header header         # stamp = window start (sim time)
uint64 window                  # window index since the simulator started
uint32 steps                   # samples in this window
float64 dt_s                   # sample period [s]
string flight_id
uint64 flight_seed             # seed of this flight (nodes with randomness reseed on a new flight_id)
geometry_msgs/Pose true_pose   # at stamp, world frame, quaternion xyzw
bool flying                    # false once the flight is over (perched, crashed, landed)
