"""A stranger on the command topic: untagged joint velocity commands at a fixed rate.

``python -m adaptive_tracker.tools.intruder --phase max=2 --phase random=1`` publishes
std_msgs/Float64MultiArray on ``joint_velocity_commands`` like any script would (no sender
tag, reliable depth 10): first ``max`` (+``--velocity`` on every joint) for 2 s, then
``random`` (uniform in [-velocity, velocity] per joint) for 1 s. A phase of 0 s lasts until
the process is stopped; ``idle`` publishes nothing (a baseline). ``--mode`` says what the
messages carry (issue 30): ``own`` a layout of its own (none: untagged), ``copy`` the layout of
the newest genuine command it received on the topic (sender tag, counter and MAC copied, its
own data), ``replay`` the genuine commands it received in the ``--replay-window`` s before the
phase, republished as they were, in order and round again, at ``--rate`` (``max`` and
``random`` phases alike; ``--sent-file`` writes the data of every message sent, as JSON, so an
observer can tell whether any of them moved the arm). Before the first phase it
waits until ``--wait-for`` (a node) subscribes to the topic and every subscription is matched,
prints ``ready``, and with ``--go-on-stdin`` waits for a line on stdin. Each phase start is
printed as ``phase <name> <stamp ns>`` and the end as ``end <stamp ns>`` (ROS time, the clock
the plant stamps its samples with), so an observer can cut its record at the same instants.
"""

import argparse
import collections
import json
import random
import signal
import sys
import threading
import time
from typing import List, Tuple

PATTERNS = ('max', 'random', 'zero', 'idle')
MODES = ('own', 'copy', 'replay')


def parse_phase(text: str) -> Tuple[str, float]:
    """Return (pattern, seconds) from ``pattern=seconds``."""
    name, _, seconds = text.partition('=')
    if name not in PATTERNS or not seconds:
        raise argparse.ArgumentTypeError(f'expected one of {"|".join(PATTERNS)}=SECONDS, '
                                         f'got {text!r}')
    return name, float(seconds)


def command(pattern: str, n: int, velocity: float, rng: random.Random) -> List[float]:
    """Return one command of ``pattern`` for ``n`` joints."""
    if pattern == 'max':
        return [velocity] * n
    if pattern == 'random':
        return [rng.uniform(-velocity, velocity) for _ in range(n)]
    return [0.0] * n


def main(argv=None) -> int:
    """Run the intruder (command line above)."""
    ap = argparse.ArgumentParser(prog='intruder', description=__doc__.split('\n')[0])
    ap.add_argument('--phase', type=parse_phase, action='append', required=True,
                    help='PATTERN=SECONDS, in order; 0 s: until stopped')
    ap.add_argument('--rate', type=float, default=200.0, help='Hz')
    ap.add_argument('--velocity', type=float, default=5.0, help='rad/s')
    ap.add_argument('--joints', type=int, default=4)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--name', default='intruder', help='node name')
    ap.add_argument('--topic', default='joint_velocity_commands')
    ap.add_argument('--wait-for', default='', help='node (fully qualified) to wait for')
    ap.add_argument('--go-on-stdin', action='store_true')
    ap.add_argument('--mode', choices=MODES, default='own',
                    help='own layout, copy the genuine layout, or replay genuine commands')
    ap.add_argument('--replay-window', type=float, default=1.0,
                    help='s of genuine commands before the phase that replay sends')
    ap.add_argument('--sent-file', default='', help='write the data sent (JSON) here')
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.nodes.command_gate import node_label

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stop.append(signum))
    node = rclpy.create_node(args.name)
    pub = node.create_publisher(Float64MultiArray, args.topic, 10)
    topic = pub.topic_name
    rng = random.Random(args.seed)
    clock = node.get_clock()
    sent = 0
    own = set()                               # data this process sent (its own echo)
    heard = collections.deque()               # (time.monotonic(), genuine message)
    recording = [True]
    executor = None
    if args.mode != 'own':
        def on_command(m):
            if tuple(m.data) not in own and recording[0]:
                heard.append((time.monotonic(), m))
                while len(heard) > 1 and heard[0][0] < heard[-1][0] - 2 * args.replay_window:
                    heard.popleft()
        node.create_subscription(Float64MultiArray, args.topic, on_command, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE))
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        threading.Thread(target=executor.spin, daemon=True).start()
    log = []                                  # data of every message sent (--sent-file)

    def say(text):
        print(text, flush=True)

    def matched():
        subs = node.get_subscriptions_info_by_topic(topic)
        names = {node_label(i.node_name, i.node_namespace) for i in subs}
        return (not args.wait_for or args.wait_for in names) and \
            pub.get_subscription_count() >= len(subs) > 0

    try:
        while not stop and not matched():
            time.sleep(0.01)
        say(f'ready {topic}')
        if args.go_on_stdin and not stop:
            sys.stdin.readline()
        period = 1.0 / args.rate
        msg = Float64MultiArray()
        replay: List = []
        for pattern, seconds in args.phase:
            say(f'phase {pattern} {clock.now().nanoseconds}')
            t0 = next_t = time.monotonic()
            if args.mode == 'replay' and not replay:
                recording[0] = False
                replay = [m for t, m in list(heard) if t >= t0 - args.replay_window]
                say(f'replaying {len(replay)} genuine commands')
                if not replay:
                    say('nothing to replay: no genuine command heard')
                    break
            while not stop and (seconds <= 0.0 or time.monotonic() - t0 < seconds):
                if pattern != 'idle':
                    if args.mode == 'replay':
                        out = replay[sent % len(replay)]
                    else:
                        out = msg
                        msg.data = command(pattern, args.joints, args.velocity, rng)
                        own.add(tuple(msg.data))
                        if args.mode == 'copy' and heard:
                            msg.layout = heard[-1][1].layout
                    pub.publish(out)
                    log.append(list(out.data))
                    sent += 1
                # pacing of a publisher, not synchronisation: the rate is the point
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            if stop:
                break
        say(f'end {clock.now().nanoseconds}')
    finally:
        if args.sent_file:
            with open(args.sent_file, 'w') as f:
                json.dump(log, f)
        say(f'sent {sent}')
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
