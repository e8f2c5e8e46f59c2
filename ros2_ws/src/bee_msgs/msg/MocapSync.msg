# Lockstep only: the mocap emulator's answer to a SimTick. Lists the poses it published on
# /bee/mocap/pose for this window (by capture stamp) and the step of the window at which each is
# delivered, so that the controller applies exactly these samples at exactly these steps.

std_msgs/Header header                      # stamp = window start
uint64 window
uint32 steps                                # samples in this window (from the SimTick)
float64 dt_s                                # sample period [s]
string flight_id
builtin_interfaces/Time[] capture_stamps    # capture stamps of the poses delivered in this window
uint32[] delivery_step                      # step index within the window of each delivery
