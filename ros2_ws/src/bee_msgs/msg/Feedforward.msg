# ILC feedforward U_d_hat (section 4.3) on the ILC time grid, in trajectory time. Latched (transient local).

std_msgs/Header header
string campaign
uint32 iteration               # version of the U_d estimate (0 = none)
string reference_sha256        # the reference trajectory file this estimate belongs to
float64 t0_s                   # trajectory time of sample 0
float64 dt_s                   # grid spacing
float64[] thrust_mps2          # correction to the normalised thrust input T [m/s^2]
float64[] tau_bar_radps2       # correction to the planar torque input tau_bar (about -J) [rad/s^2]
