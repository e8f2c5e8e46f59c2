# Controller internals for recording, the ILC and monitoring (>= 500 Hz).

uint8 MODE_IDLE = 0
uint8 MODE_HOVER = 1
uint8 MODE_TRAJECTORY = 2
uint8 MODE_PERCH_WAIT = 3      # hovering, waiting for the hover gate (sections 4.4, 5.6)
uint8 MODE_PERCH = 4           # flying the perching reference with the ILC feedforward
uint8 MODE_ABORT = 5
uint8 MODE_OPEN_LOOP = 6       # open-loop trimming flight (sec. 5.2): no feedback, tau_c = tau_o_hat

std_msgs/Header header         # stamp = controller step time
uint8 mode
string mode_reason
string controller_type         # "single_loop" (section 3) or "cascaded" (figure 4 baseline)
float64 traj_time_s            # reference time being tracked (after the eq. 63 shift), NaN when none
uint32 ff_iteration            # ILC iteration of the feedforward in use (0 = none)

geometry_msgs/Point ref_position_m
geometry_msgs/Vector3 ref_velocity_mps
geometry_msgs/Vector3 ref_accel_mps2

geometry_msgs/Point position_m         # estimated (filtered mocap)
geometry_msgs/Vector3 velocity_mps
geometry_msgs/Vector3 accel_mps2
geometry_msgs/Quaternion orientation   # xyzw, body to world
geometry_msgs/Vector3 omega_body_radps
float64 mocap_stale_s                  # age of the newest accepted mocap sample

float64 gamma_mps2             # measured normalised thrust |r_ddot - g| (eq. 11 text)
float64 s_gamma                # eq. 8
geometry_msgs/Vector3 s_tau    # S_tau_hat, eq. 27
float64 lyapunov_v             # eq. 36
float64 eps_i                  # thrust misalignment estimates (eq. 19) [rad]
float64 eps_j
geometry_msgs/Vector3 tau_o_n_m # torque offset estimates (eq. 30) [N m]
float64 t_o_mps2               # thrust offset estimate (eq. 20) [m/s^2]

float64 thrust_cmd_n
geometry_msgs/Vector3 torque_cmd_n_m
float64 ff_thrust_mps2         # ILC thrust correction applied at this step
float64 ff_tau_bar_radps2      # ILC planar torque correction applied at this step
