# Drive voltages of the two piezo bending actuators, as a block of consecutive samples.
# In lockstep simulation one message carries one lockstep window (e.g. 40 samples = 4 ms at 10 kHz);
# in real-time operation one message carries one controller block (docs/interfaces.md), played by
# the drive output at the stamps of its samples.

uint32 LIMIT_RAIL = 1          # a voltage was clipped to the rail [0, rail_v]
uint32 LIMIT_AMPLITUDE = 2     # an amplitude was clipped to its limit
uint32 LIMIT_BIAS = 4          # the mean-stroke bias was clipped to its limit
uint32 LIMIT_SLEW = 8          # a sample-to-sample change was clipped by the slew limit
uint32 LIMIT_THRUST = 16       # the thrust command exceeded what the drive can give
uint32 WATCHDOG = 32           # no command in time: the drive is ramping down to zero

std_msgs/Header header         # stamp = time of sample 0 (sim time in lockstep, wall clock in real time)
uint64 sequence                # block counter since the mapper started
float64 dt_s                   # sample period [s] (1e-4 at 10 kHz)
float64[] voltage_left_v       # left actuator drive voltage per sample [V], within [0, rail]
float64[] voltage_right_v      # right actuator drive voltage per sample [V], within [0, rail]
float64[] carrier_phase_rad    # carrier phase per sample [rad], 2*pi*f*t wrapped to [0, 2*pi)
uint32 limit_flags             # OR of the LIMIT_* / WATCHDOG bits hit within this block
uint64 limit_hits_total        # samples with any limit hit since start
uint32 lookahead_samples       # real time: the last N samples hold the block's last command (zero-order hold of
                               # the command, the carrier running on), played only where no newer block's samples
                               # arrive before their step begins; 0 in lockstep
