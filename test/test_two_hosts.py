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
import struct
import subprocess
import sys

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


def test_script_refuses_without_root_and_says_so():
    if os.geteuid() != 0:
        proc = subprocess.run(['bash', str(SCRIPT), 'up'], capture_output=True, text=True)
    else:       # root here: drop to nobody for the one call
        proc = subprocess.run(['setpriv', '--reuid=65534', '--regid=65534', '--clear-groups',
                               'bash', str(SCRIPT), 'up'], capture_output=True, text=True)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert 'needs root' in proc.stderr


def test_profile_is_udp_only_with_both_hosts_as_initial_peers():
    from xml.etree import ElementTree

    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ElementTree.parse(REPO / 'config' / two_hosts.PROFILE).getroot()
    assert [t.text for t in root.findall('.//f:transport_descriptor/f:type', ns)] == ['UDPv4']
    assert root.find('.//f:useBuiltinTransports', ns).text == 'false'
    peers = [a.text for a in root.findall('.//f:initialPeersList//f:address', ns)]
    assert peers == [two_hosts.PLANT_ADDR, two_hosts.CTRL_ADDR]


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
