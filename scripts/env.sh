# Source this file (bash): `source scripts/env.sh`. Run scripts/bootstrap first.
# Activates .venv, points ament at it and sources the colcon workspace in install/.

_at_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

export VIRTUAL_ENV="$_at_root/.venv"
case ":$PATH:" in
    *":$VIRTUAL_ENV/bin:"*) ;;
    *) export PATH="$VIRTUAL_ENV/bin:$PATH" ;;
esac
unset PYTHONHOME
# ament_index looks for rclpy and the message packages here; must be set before setup.bash.
export AMENT_PREFIX_PATH="$VIRTUAL_ENV"

if [[ -f "$_at_root/install/setup.bash" ]]; then
    # colcon's setup.bash reads unset variables: it fails under `set -u`.
    case $- in *u*) _at_had_u=1 ;; *) _at_had_u=0 ;; esac
    set +u
    # shellcheck disable=SC1091
    source "$_at_root/install/setup.bash"
    if [[ $_at_had_u == 1 ]]; then set -u; fi
    unset _at_had_u
else
    echo "env.sh: $_at_root/install/setup.bash not found; run scripts/bootstrap" >&2
fi

export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset _at_root
