# Environment of the beeflight workspace; sourced by ./bee, the Makefile and the tests.
# Usage: source tools/env.sh   (from any directory; needs `make setup` to have run once)
_bee_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export BEE_ROOT="$_bee_root"
if [ ! -x "$BEE_ROOT/.venv/bin/python" ]; then
  echo "beeflight: no .venv yet; run 'make setup' in $BEE_ROOT" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$BEE_ROOT/.venv/bin/activate"
# The PyPI ROS wheels install their share/ and lib/ under the venv prefix; the venv's
# activate script does not set the ROS prefix variables, so set them here.
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
if [ -f "$BEE_ROOT/ros2_ws/install/setup.bash" ]; then
  # colcon's setup scripts reference unset variables; relax nounset while sourcing them.
  _bee_u=$(set +o | grep nounset); set +u
  # shellcheck disable=SC1091
  source "$BEE_ROOT/ros2_ws/install/setup.bash"
  eval "$_bee_u"; unset _bee_u
fi
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# Who may steer the robot: DDS discovery stays on this host unless the user chooses a network
# (Jazzy's own default is SUBNET). Opt in explicitly, e.g. ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, or
# keep LOCALHOST and name the other hosts in ROS_STATIC_PEERS="10.0.0.2;10.0.0.3" (README, "Splitting
# the graph over machines").
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset _bee_root
