"""Plant and controller on two hosts (network namespaces, UDP only): tools/two_hosts.py.

The live test needs root and ``ip netns`` (CI runs as root here) and is skipped with the
reason otherwise. It runs ``python -m adaptive_tracker.tools.two_hosts --quick``: the clean
link for half a period after the first, then the plant's veth pulled for 1 s. Every wait
in the tool is on a condition with a deadline, every figure asserted is from the plant's
stamps and positions; nothing asserts wall-clock timing.
"""

import json
import math
import os
from pathlib import Path
import shutil
import struct
import subprocess
import sys
import tempfile

import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.sim.simulate import smooth_start_acceleration
from adaptive_tracker.tools import two_hosts, wire

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / 'scripts' / 'two_hosts'


def test_zero_udp_checksum_only_touches_first_ipv4_udp_fragments():
    eth = bytes(12) + struct.pack('!H', 0x0800)
    ip = bytearray(20)
    ip[0] = 0x45
    ip[9] = 17                                   # UDP
    udp = struct.pack('!HHHH', 1, 2, 8 + 4, 0xBEEF) + b'data'
    frame = bytearray(eth + ip + udp)
    wire.zero_udp_checksum(frame)
    assert frame[14 + 20 + 6:14 + 20 + 8] == b'\0\0'
    later = bytearray(eth + ip + udp)
    struct.pack_into('!H', later, 20, 5)         # fragment offset 5: no UDP header here
    before = bytes(later)
    wire.zero_udp_checksum(later)
    assert bytes(later) == before
    arp = bytearray(bytes(12) + struct.pack('!H', 0x0806) + bytes(28))
    wire.zero_udp_checksum(arp)
    assert arp == bytearray(bytes(12) + struct.pack('!H', 0x0806) + bytes(28))


def test_wire_refuses_bad_figures():
    with pytest.raises(ValueError, match='jitter must be in'):
        wire.Wire('a', 'b', delay=0.001, jitter=0.002, loss=0.0)
    with pytest.raises(ValueError, match='loss must be in'):
        wire.Wire('a', 'b', delay=0.0, jitter=0.0, loss=1.5)


def _refusals():
    """Yield (who, argv, cwd): ways to run ``scripts/two_hosts up`` without the capability.

    Nothing here needs another user to read the checkout (issue 29: root's checkout under a
    mode-700 /root). As root: root itself with every capability dropped (setpriv's bounding
    set; the uid stays 0, so the checkout's owner still enters it), and ``nobody`` running a
    copy of the script from a world-enterable directory of its own.
    """
    if os.geteuid() != 0:
        yield 'this user', ['bash', str(SCRIPT), 'up'], None
        return
    if shutil.which('setpriv') is None:
        pytest.skip('as root the refusal is tested through setpriv (util-linux), not found')
    yield ('root without capabilities',
           ['setpriv', '--inh-caps=-all', '--ambient-caps=-all', '--bounding-set=-all',
            'bash', str(SCRIPT), 'up'], None)
    spare = Path(tempfile.mkdtemp(prefix='at-two-hosts-', dir='/tmp'))
    try:
        (spare / 'scripts').mkdir()
        shutil.copy(SCRIPT, spare / 'scripts' / 'two_hosts')
        for d in (spare, spare / 'scripts'):
            d.chmod(0o755)
        (spare / 'scripts' / 'two_hosts').chmod(0o755)
        yield ('nobody', ['setpriv', '--reuid=65534', '--regid=65534', '--clear-groups',
                          'bash', str(spare / 'scripts' / 'two_hosts'), 'up'], spare)
    finally:
        shutil.rmtree(spare, ignore_errors=True)


def test_script_refuses_without_root_and_says_so():
    seen = []
    for who, argv, cwd in _refusals():
        proc = subprocess.run(argv, capture_output=True, text=True, cwd=cwd, timeout=60)
        assert proc.returncode == 3, (who, proc.stdout + proc.stderr)
        assert 'needs root' in proc.stderr, (who, proc.stderr)
        seen.append(who)
    assert seen == (['this user'] if os.geteuid() != 0
                    else ['root without capabilities', 'nobody'])


def test_has_net_caps_reads_the_effective_set(tmp_path):
    status = tmp_path / 'status'
    for eff, held in (('0000000000000000', False), ('0000000000001000', False),
                      ('0000000000201000', True), ('000001ffffffffff', True)):
        status.write_text(f'Name:\tx\nCapInh:\t0000000000000000\nCapEff:\t{eff}\n')
        assert two_hosts.has_net_caps(str(status)) is held, eff
    assert two_hosts.has_net_caps(str(tmp_path / 'absent')) is False


def test_refusal_passes_from_a_checkout_in_a_mode_700_directory(tmp_path):
    """Issue 29, kept true: the refusal test from a copy of the checkout under a private dir.

    ROS's Docker images run as root with the workspace under /root (mode 700); the copy
    stands for it, for root and for a normal user alike.
    """
    private = tmp_path / 'private'
    private.mkdir(mode=0o700)
    private.chmod(0o700)
    clone = private / 'ws'
    shutil.copytree(REPO, clone, symlinks=True, ignore=shutil.ignore_patterns(
        '.git', '.venv', 'build', 'install', 'log', '__pycache__', '*.nbi', '*.nbc'))
    proc = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
         'test/test_two_hosts.py', '-k', 'refuses_without_root'],
        cwd=clone, capture_output=True, text=True, timeout=300,
        env=dict(os.environ, PYTHONPATH=str(clone)))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert '1 passed' in proc.stdout, proc.stdout[-3000:]


def test_profile_is_udp_only_with_both_hosts_as_initial_peers():
    from xml.etree import ElementTree

    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ElementTree.parse(REPO / 'config' / two_hosts.PROFILE).getroot()
    assert [t.text for t in root.findall('.//f:transport_descriptor/f:type', ns)] == ['UDPv4']
    assert root.find('.//f:useBuiltinTransports', ns).text == 'false'
    peers = [a.text for a in root.findall('.//f:initialPeersList//f:address', ns)]
    assert peers == [two_hosts.PLANT_ADDR, two_hosts.CTRL_ADDR]


@pytest.mark.live         # the tool's loop: in the serial pass (conftest.py)
@pytest.mark.skipif(two_hosts.can_run() is not None,
                    reason=f'two hosts need root and ip netns: {two_hosts.can_run()}')
def test_two_hosts_track_stop_when_the_link_is_pulled_and_resume(tmp_path):
    out = tmp_path / 'two_hosts.json'
    cmd = [sys.executable, '-m', 'adaptive_tracker.tools.two_hosts', '--quick',
           '--periods', '0.5', '--pull-seconds', '1', '--json', str(out), '--out',
           str(tmp_path / 'logs'), '--domain', os.environ['ROS_DOMAIN_ID'],
           '--name', f'at2h-test-{os.getpid()}']
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    print(proc.stdout + proc.stderr)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert 'down: at2h-test' in proc.stdout                   # torn down
    r = json.loads(out.read_text())
    # UDP only: no Fast DDS shared-memory segment in any process; found across the link
    assert r['shm_maps'] == {'controller': [], 'plant': [], 'recorder': []}
    assert r['alive'] and r['exit_codes'] == {'controller': 0, 'plant': 0}
    clean = r['cases']['clean']
    assert clean['samples'] > 20 and clean['latency_samples'] > 20, clean
    # bounded: the paper's claim is < 1 mm; on a loaded 2-vCPU machine late ticks add more
    assert clean['max_e_mm'] < 10.0, clean
    pulled = r['cases']['link pulled']
    timeout = params.spec(params.PLANT_PARAMS, 'command_timeout').default
    # once the link was down the arm moved for command_timeout at most (q_dot = u: the
    # distance it moved over its speed), counted from when the plant process took its last
    # command; on a loaded machine it takes it late (measured: up to 25 ms after the link
    # went down, docs/performance.md (k)), hence the bound of twice the timeout from the
    # link; then it stood still
    assert pulled['moved_after_down_ms'] <= 2 * timeout * 1e3, pulled
    assert pulled['still_while_down'] and pulled['samples_while_down'] > 100, pulled
    # resumed without a spike: the first command after the link came back is a smooth
    # start's first step from rest (0.0007-0.08 rad/s measured; 5 rad/s is the limit)
    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)
    assert pulled['first_command_resume'] <= a_max * 0.01, pulled
    assert pulled['max_command_resume'] <= LawConfig().max_joint_velocity, pulled
    assert math.isfinite(pulled['max_e_after_ramp_mm']) and pulled['max_e_after_ramp_mm'] < 10.0
