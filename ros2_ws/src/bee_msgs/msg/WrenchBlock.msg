# Controller output: stroke-averaged thrust and body torques, as a block of consecutive samples.
# Same block rule as DriveSignal (one lockstep window per message; in real time a block of
# node.rt_block_samples samples computed node.rt_lead_s before sample 0 is due).

std_msgs/Header header         # stamp = time of sample 0 (real time: its due time); frame_id = body frame name
uint64 sequence                # block counter since the controller started
string flight_id               # flight the block belongs to (the mapper resets its state on a new one)
float64 dt_s                   # sample period [s]
float64[] thrust_n             # thrust along body k [N]
float64[] torque_x_n_m          # body roll torque (about i) [N m]
float64[] torque_y_n_m          # body pitch torque (about j) [N m]
float64[] torque_z_n_m          # body yaw torque (about k) [N m]
bool armed                     # false: the drive must be zero (idle or aborted)
