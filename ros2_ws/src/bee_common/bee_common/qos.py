"""QoS profiles of the beeflight topics (one place, so publishers and recorders agree)."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# 10 kHz blocks, lockstep ticks, mocap: reliable (lockstep must not lose a window), deep enough
# for the recorder to ride through a scheduling stall of ~0.4 s at 500 windows/s (a reliable KEEP_LAST
# writer drops what a slow reader has not acknowledged once its history is full). Deeper (1000) was
# tried: Fast DDS then timed out sending service responses.
STREAM_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=200, durability=DurabilityPolicy.VOLATILE)
EVENT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                       depth=200, durability=DurabilityPolicy.VOLATILE)
# The ILC feedforward is latched: a controller that starts late still gets the estimate in force.
LATCHED_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
