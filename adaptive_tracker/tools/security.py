"""What DDS security and cell isolation this install has: measured, not assumed.

``python -m adaptive_tracker.tools.security`` (README, "Deployment and security"):

1. The Fast DDS library the RMW loads (found in ``/proc/self/maps``): how often the names
   of the DDS Security builtin plugins occur in it (a build with security contains
   ``dds.sec.auth``, ``builtin.PKI-DH``, ``builtin.Access-Permissions``,
   ``builtin.AES-GCM-GMAC``).
2. A node started with ``ROS_SECURITY_ENABLE=true`` under ``ROS_SECURITY_STRATEGY``
   Enforce and Permissive, without a keystore and with one whose enclave holds the six
   files SROS2 would create (placeholders: the RMW decides before reading them).
3. Isolation: whether a node in this process discovers one in a child process within
   ``--wait`` s, across ROS domains, with ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` with and
   without ``ROS_STATIC_PEERS``, and with the child in a network namespace of its own
   (``unshare -n``, needs root) with Fast DDS's default transports and with UDP only.
4. The UDP ports a node listens on (``ss -ulnp``) in domain 5, with
   ``ROS_AUTOMATIC_DISCOVERY_RANGE`` SUBNET and LOCALHOST: what a firewall has to close.
5. With ``--discovery-runs N``: how long a node started in a new process takes to see a
   publisher that is already running (the reason for ``command_claim_wait``).

``python -m adaptive_tracker.tools.security keygen FILE`` writes a new command key (32
random bytes as hex, core/signing.py) to FILE with mode 0600, and refuses to overwrite one
(``--force`` does); it prints the key's id, which the nodes show in ``/diagnostics``
(``command_signing``). ``python -m adaptive_tracker.tools.security keyid FILE`` prints the id
of an existing key after the same checks the nodes make.
"""

import argparse
import os
from pathlib import Path
import random
import shutil
import subprocess
import sys
import tempfile
import time

PLUGIN_NAMES = ('dds.sec.auth', 'dds.sec.access', 'dds.sec.crypto', 'builtin.PKI-DH',
                'builtin.Access-Permissions', 'builtin.AES-GCM-GMAC')
ENCLAVE_FILES = ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem',
                 'governance.p7s', 'permissions.p7s')
CHILD = ('import rclpy, time; rclpy.init(); n = rclpy.create_node("{name}"); '
         'print("node created", flush=True); time.sleep({seconds})')
SECURITY_ENV = ('ROS_SECURITY_ENABLE', 'ROS_SECURITY_STRATEGY', 'ROS_SECURITY_KEYSTORE',
                'ROS_SECURITY_ENCLAVE_OVERRIDE')


def fastdds_library() -> Path:
    """Return the libfastrtps this Python's RMW loads."""
    import rclpy

    rclpy.init()
    node = rclpy.create_node('security_probe')
    try:
        for line in Path('/proc/self/maps').read_text().splitlines():
            path = line.split()[-1]
            if '/libfastrtps.so' in path:
                return Path(path)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    raise RuntimeError('no libfastrtps in /proc/self/maps: is the RMW rmw_fastrtps_cpp?')


def try_node(env_update) -> str:
    """Start a node in a child process with ``env_update``; return its outcome in a line."""
    env = {k: v for k, v in os.environ.items() if k not in SECURITY_ENV}
    env.update(env_update)
    proc = subprocess.run([sys.executable, '-c', CHILD.format(name='secure_probe', seconds=0)],
                          env=env, capture_output=True, text=True, timeout=60)
    if proc.returncode == 0:
        return 'node created (no error, no warning)' if not proc.stderr.strip() else \
            f'node created; stderr: {proc.stderr.strip().splitlines()[-1]}'
    lines = [x for x in proc.stderr.splitlines() if 'Error' in x or 'error' in x]
    return f'refused (exit {proc.returncode}): ' + (lines[-1].strip() if lines else '?')


def discovers(child_env, parent_env, wait: float, prefix=()) -> str:
    """Return whether this process sees a node started in a child with ``child_env``."""
    import rclpy

    saved = {k: os.environ.get(k) for k in parent_env}
    os.environ.update(parent_env)
    name = f'isolation_probe_{random.randrange(10**6)}'
    env = dict(os.environ)
    env.update(child_env)
    context = rclpy.Context()
    try:
        rclpy.init(context=context)
        node = rclpy.create_node('isolation_watcher', context=context)
        child = subprocess.Popen([*prefix, sys.executable, '-c',
                                  CHILD.format(name=name, seconds=wait + 5)],
                                 env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True)
        try:
            started = child.stdout.readline().strip() == 'node created'
            t0 = time.monotonic()
            seen = False
            while started and not seen and time.monotonic() - t0 < wait:
                seen = name in [n for n, _ in node.get_node_names_and_namespaces()]
                time.sleep(0.02)
            if not started:
                return f'child did not start: {child.stdout.read().strip()[-200:]}'
            return f'seen after {time.monotonic() - t0:.2f} s' if seen else \
                f'not seen within {wait:g} s'
        finally:
            child.kill()
            child.wait()
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def listening_ports(discovery_range: str) -> str:
    """Return the UDP ports a child node in domain 5 listens on, per ``ss -ulnp``."""
    env = dict(os.environ, ROS_DOMAIN_ID='5', ROS_AUTOMATIC_DISCOVERY_RANGE=discovery_range)
    child = subprocess.Popen([sys.executable, '-c', CHILD.format(name='port_probe', seconds=30)],
                             env=env, stdout=subprocess.PIPE, text=True)
    try:
        child.stdout.readline()
        out = subprocess.run(['ss', '-ulnp'], capture_output=True, text=True).stdout
        ports = sorted({line.split()[3] for line in out.splitlines()
                        if f'pid={child.pid},' in line}, key=lambda a: a.rsplit(':', 1)[1])
        return ', '.join(ports)
    finally:
        child.kill()
        child.wait()


def discovery_times(runs: int) -> str:
    """Return how long new processes took to see a publisher already running (sorted)."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    probe = ('import time, rclpy; from std_msgs.msg import Float64MultiArray; rclpy.init(); '
             'n = rclpy.create_node("newcomer"); p = n.create_publisher(Float64MultiArray, '
             '"discovery_probe", 10); t0 = time.monotonic()\n'
             'while len(n.get_publishers_info_by_topic("/discovery_probe")) < 2: '
             'time.sleep(0.001)\nprint(time.monotonic() - t0)')
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('old_timer', context=context)
        node.create_publisher(Float64MultiArray, 'discovery_probe', 10)
        times = sorted(float(subprocess.run([sys.executable, '-c', probe], capture_output=True,
                                            text=True, timeout=60).stdout)
                       for _ in range(runs))
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    slow = sum(t > 1.0 for t in times)
    return (f'min {times[0] * 1e3:.1f} ms, median {times[len(times) // 2] * 1e3:.1f} ms, '
            f'max {times[-1]:.2f} s; {slow} of {runs} over 1 s')


def keys_main(argv) -> int:
    """``keygen FILE`` / ``keyid FILE`` (module docstring)."""
    from adaptive_tracker.core import signing

    ap = argparse.ArgumentParser(prog=f'security {argv[0]}',
                                 description='write a command key (mode 0600)'
                                 if argv[0] == 'keygen' else "print a command key's id")
    ap.add_argument('file', help='key file')
    if argv[0] == 'keygen':
        ap.add_argument('--force', action='store_true', help='overwrite an existing file')
    args = ap.parse_args(argv[1:])
    try:
        if argv[0] == 'keygen':
            key = signing.write_key(args.file, overwrite=args.force)
            print(f'wrote {args.file} (mode 0600): key id {signing.key_id(key)}')
        else:
            print(f'{args.file}: key id {signing.key_id(signing.load_key(args.file))}')
    except signing.KeyFileError as err:
        print(f'security {argv[0]}: {err}', file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    """Run the measurements and print them, or ``keygen FILE`` / ``keyid FILE``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ('keygen', 'keyid'):
        return keys_main(argv)
    ap = argparse.ArgumentParser(prog='security', description=__doc__.split('\n')[0],
                                 epilog='also: security keygen FILE [--force], '
                                 'security keyid FILE')
    ap.add_argument('--discovery-runs', type=int, default=0,
                    help='also time discovery of a running publisher by N new processes')
    ap.add_argument('--wait', type=float, default=6.0,
                    help='s to wait for discovery (a running node was found after up to '
                         '2.72 s here)')
    args = ap.parse_args(argv)
    # a domain of its own (0 is everyone's default), discovery on this host unless set
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    lib = fastdds_library()
    data = lib.read_bytes()
    print(f'1. {lib.resolve()} ({len(data)} bytes)')
    for name in PLUGIN_NAMES:
        print(f'   {name:28} occurs {data.count(name.encode())} times')

    print('2. ROS_SECURITY_ENABLE=true:')
    with tempfile.TemporaryDirectory(prefix='keystore_') as keystore:
        enclave = Path(keystore) / 'enclaves'
        enclave.mkdir()
        for f in ENCLAVE_FILES:
            (enclave / f).write_text('placeholder\n')
        for strategy in ('Enforce', 'Permissive'):
            for label, extra in (('no keystore', {}),
                                 ('keystore with the enclave files',
                                  {'ROS_SECURITY_KEYSTORE': keystore})):
                outcome = try_node({'ROS_SECURITY_ENABLE': 'true',
                                    'ROS_SECURITY_STRATEGY': strategy, **extra})
                print(f'   {strategy:10} {label:32} -> {outcome}')

    print(f'3. Discovery of a node in a child process (waiting up to {args.wait:g} s):')
    domain = random.SystemRandom().randint(1, 100)
    local = {'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
             'ROS_STATIC_PEERS': ''}
    off = dict(local, ROS_AUTOMATIC_DISCOVERY_RANGE='OFF')
    netns = ['unshare', '-n', 'sh', '-c', 'ip link set lo up && exec "$0" "$@"']
    cases = [
        ('same domain, LOCALHOST', local, local, ()),
        ('child in ROS_DOMAIN_ID + 1', dict(local, ROS_DOMAIN_ID=str(domain + 1)), local, ()),
        ('both ROS_AUTOMATIC_DISCOVERY_RANGE=OFF', off, off, ()),
        ('both OFF, ROS_STATIC_PEERS=127.0.0.1', dict(off, ROS_STATIC_PEERS='127.0.0.1'),
         dict(off, ROS_STATIC_PEERS='127.0.0.1'), ()),
    ]
    if os.geteuid() == 0 and shutil.which('unshare') and shutil.which('ip'):
        cases += [
            ('child in a network namespace', local, local, netns),
            ('... and FASTDDS_BUILTIN_TRANSPORTS=UDPv4', dict(
                local, FASTDDS_BUILTIN_TRANSPORTS='UDPv4'), local, netns),
        ]
    else:
        print('   (network namespace cases skipped: need root, unshare and ip)')
    for label, child_env, parent_env, prefix in cases:
        print(f'   {label:42} -> {discovers(child_env, parent_env, args.wait, prefix)}',
              flush=True)
    if shutil.which('ss'):
        print('4. UDP ports of a node in ROS_DOMAIN_ID=5 (ss -ulnp):')
        for discovery_range in ('SUBNET', 'LOCALHOST'):
            print(f'   {discovery_range:10} {listening_ports(discovery_range)}', flush=True)
    if args.discovery_runs:
        print(f'5. A new process sees a running publisher after: '
              f'{discovery_times(args.discovery_runs)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
