# Lockstep only: how far the flight recorder has written the current flight. The plant simulator
# waits (sim.recorder_max_lag_windows) when the recorder falls behind, so that no queue between the
# graph and the recorder (KEEP_LAST, depth 200) can overflow and lose messages.

std_msgs/Header header          # stamp = wall clock of the report
string flight_id                # flight of the SimTick messages being recorded
uint64 window                   # latest SimTick window written to the record; 0 = the record of
                                # flight_id is open and none of its ticks is written yet
