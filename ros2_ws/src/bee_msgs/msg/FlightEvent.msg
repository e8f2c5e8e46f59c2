# Discrete flight events (any node -> all).

uint8 ARMED = 1
uint8 HOVER_READY = 2
uint8 PERCH_START = 3
uint8 CONTACT = 4
uint8 PERCHED = 5
uint8 CRASHED = 6
uint8 ABORTED = 7
uint8 ENDED = 8
uint8 BOUNCED = 9
uint8 LANDED = 10
uint8 DETACHED = 11
uint8 TRAJECTORY_DONE = 12
uint8 OPEN_LOOP_DONE = 13       # an open-loop trimming flight (sec. 5.2) reached its duration

std_msgs/Header header         # stamp = time of the event
uint8 kind
string source                  # node name
string flight_id               # e.g. campaign/iter003/attempt02
string reason                  # human-readable detail (why aborted, outcome of the flight, ...)
geometry_msgs/Point position_m # position at the event
geometry_msgs/Vector3 velocity_mps
float64 tilt_rad               # angle between body k and world K
float64 normal_speed_mps       # speed towards the wall at contact (0 when not a contact)
float64 closest_x_m            # closest approach to the wall plane during the flight so far (X, world)
