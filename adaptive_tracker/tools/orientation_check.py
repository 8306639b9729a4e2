"""Judge a recorded `task: pose` run: the tool against desired_pose, by an FK not the project's.

``python -m adaptive_tracker.tools.orientation_check RUN.mcap --robot panda --period 3.1416``
reads joint_states, ee_pose (ee_pose_true when the plant's sensor is not exact) and
desired_pose from a recording (``demo --record``; the loop in the root namespace). Each
desired_pose is stamped with the pose it was compared with, and an ideal plant stamps
ee_pose and joint_states of one instant alike: the tool's orientation is yourdfpy's FK of
those joints (sim/tool_orientation.py) against desired_pose's orientation, the tip ee_pose
against its position. "After T" is from the first desired_pose plus ``--period`` plus half
the smooth start (the path time lags the clock by that much). Prints one JSON object: max
position error (mm) and orientation error (mrad) after T and in the last period, and how
many desired_pose messages were matched.
"""

import argparse
import json
import math
import sys

from adaptive_tracker.core.robots import load_robot
from adaptive_tracker.sim.tool_orientation import orientation_metrics, UrdfOrientation
from adaptive_tracker.tools.recording import read_recording


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def is_pose_run(paths) -> bool:
    """Return whether the recording's desired_pose carries an orientation (task pose)."""
    rec = read_recording(paths, ('desired_pose', '/desired_pose'))
    for m in rec.messages:
        o = m.msg.pose.orientation
        if (o.x, o.y, o.z, o.w) not in ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)):
            return True
    return False


def check(paths, robot_name: str, period: float, ramp: float = 0.5,
          periods: int = 0) -> dict:
    """Return the figures of the recording ``paths`` (see the module's docstring)."""
    names = ('joint_states', 'ee_pose', 'ee_pose_true', 'desired_pose')
    rec = read_recording(paths, [f'{ns}{n}' for n in names for ns in ('', '/')])
    robot = load_robot(robot_name)
    checker = UrdfOrientation.of_robot(robot)
    if checker is None:
        raise SystemExit(f'orientation_check: no URDF for robot {robot_name}')
    joints, tips, desired = {}, {}, []
    truth = any(m.topic.lstrip('/') == 'ee_pose_true' for m in rec.messages)
    for m in rec.messages:
        msg, topic = m.msg, m.topic.lstrip('/')
        if topic == 'joint_states':
            index = {n: i for i, n in enumerate(msg.name)}
            joints[_ns(msg.header.stamp)] = [msg.position[index[n]] for n in robot.joint_names]
        elif topic == ('ee_pose_true' if truth else 'ee_pose'):
            p = msg.pose.position
            tips[_ns(msg.header.stamp)] = (p.x, p.y, p.z)
        elif topic == 'desired_pose':
            p, o = msg.pose.position, msg.pose.orientation
            desired.append((_ns(msg.header.stamp), (p.x, p.y, p.z), (o.x, o.y, o.z, o.w)))
    matched = [(t, xd, qd) for t, xd, qd in desired if t in joints and t in tips]
    if not matched:
        raise SystemExit('orientation_check: no desired_pose matches a joint state and a pose')
    t0 = matched[0][0]
    s = [(t - t0) * 1e-9 - 0.5 * ramp for t, _, _ in matched]
    if periods:           # the first ``periods`` only (a demo records on after its end)
        keep = [k for k, si in enumerate(s) if si <= periods * period]
        matched, s = [matched[k] for k in keep], [s[k] for k in keep]
    else:
        periods = max(int(s[-1] / period + 1e-9), 1)
    out = orientation_metrics(checker, [joints[t] for t, _, _ in matched], s,
                              [qd for _, _, qd in matched], period, periods)
    err = [math.dist(tips[t], xd) for t, xd, _ in matched]
    after = [e for e, si in zip(err, s) if si >= period]
    last = [e for e, si in zip(err, s) if si >= (periods - 1) * period]
    out.update({'matched': len(matched), 'desired_pose': len(desired),
                'max_e_after_T_mm': 1e3 * max(after) if after else None,
                'max_e_last_period_mm': 1e3 * max(last) if last else None,
                'periods_seen': periods, 'tip_from': 'ee_pose_true' if truth else 'ee_pose',
                'robot': robot_name, 'joint_states': len(joints)})
    del out['max_tool_rotation_from_start_deg']   # from the first matched, not the start
    return out


def main(argv=None) -> int:
    """Command line: print the figures of one recording as JSON."""
    ap = argparse.ArgumentParser(prog='orientation_check', description=__doc__.split('\n')[0])
    ap.add_argument('recording', nargs='+', help='MCAP file(s) of one run, in order')
    ap.add_argument('--robot', required=True, help='the robot of the run (shipped name)')
    ap.add_argument('--period', type=float, required=True, help='the path period T, s')
    ap.add_argument('--ramp', type=float, default=0.5, help='smooth_start_duration, s')
    ap.add_argument('--periods', type=int, default=0,
                    help='judge the first N periods only (default: the whole recording)')
    args = ap.parse_args(argv)
    print(json.dumps(check(args.recording, args.robot, args.period, args.ramp,
                           args.periods)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
