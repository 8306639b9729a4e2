"""Signed commands, ROS-free (core/signing.py): keys, the MAC, the counter, the verdicts."""

import hashlib
import hmac
import os
import stat
import struct

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from adaptive_tracker.core import signing
from adaptive_tracker.core.signing import Rejection, Signer, Verifier

TOPIC = '/joint_velocity_commands'
GID = '01.0f.aa'


def labels(sender, counter, tag):
    return [f'sender={sender}', f'counter={counter}', f'hmac-sha256={tag}']


def signed(signer, data):
    c, tag = signer.sign(data)
    return labels(signer.sender, c, tag), list(data)


# ------------------------------------------------------------------------ key files
def test_write_key_is_0600_hex_and_refuses_to_overwrite(tmp_path):
    path = tmp_path / 'cmd.key'
    old = os.umask(0)            # even with a permissive umask
    try:
        key = signing.write_key(path)
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert len(key) == signing.KEY_BYTES
    assert path.read_text() == key.hex() + '\n'
    assert signing.load_key(path) == key
    with pytest.raises(signing.KeyFileError, match='exists; refusing to overwrite'):
        signing.write_key(path)
    assert signing.load_key(path) == key
    os.chmod(path, 0o644)
    again = signing.write_key(path, overwrite=True)
    assert again != key and stat.S_IMODE(os.stat(path).st_mode) == 0o600


@pytest.mark.parametrize('mode', [0o640, 0o604, 0o644, 0o620, 0o602, 0o660])
def test_a_key_group_or_others_can_access_is_refused_with_the_reason(tmp_path, mode):
    path = tmp_path / 'cmd.key'
    signing.write_key(path)
    os.chmod(path, mode)
    with pytest.raises(signing.KeyFileError, match=f'has mode {mode:04o}: group or others '
                       f'can access it.*as ssh refuses.*chmod 600 {path}'):
        signing.load_key(path)


def test_bad_key_files_are_refused_with_the_reason(tmp_path):
    with pytest.raises(signing.KeyFileError, match='No such file'):
        signing.load_key(tmp_path / 'missing')
    with pytest.raises(signing.KeyFileError, match='not a regular file'):
        signing.load_key(tmp_path)
    for text, why in (('not hex at all', 'does not hold a hex key'),
                      ('00' * 8, '8-byte key; at least 16')):
        path = tmp_path / 'k'
        path.unlink(missing_ok=True)
        path.write_text(text)
        os.chmod(path, 0o600)
        with pytest.raises(signing.KeyFileError, match=why):
            signing.load_key(path)
    path.write_text('ab' * 16 + '\n')
    os.chmod(path, 0o400)              # read-only for the owner is fine
    assert signing.load_key(path) == bytes.fromhex('ab' * 16)


def test_key_id_names_a_key_without_revealing_it():
    a, b = signing.generate_key(), signing.generate_key()
    assert signing.key_id(a) != signing.key_id(b) and len(signing.key_id(a)) == 8
    assert signing.key_id(a) not in a.hex()


# ------------------------------------------------------------------------ the MAC
def test_the_mac_is_the_standard_hmac_sha256_of_the_documented_bytes():
    key = signing.generate_key()
    data = [0.1, -0.2, 0.3, -0.4]
    s, t = GID.encode(), TOPIC.encode()
    expected = (b'adaptive_tracker command v1\x00' + (12345).to_bytes(8, 'big') +
                len(s).to_bytes(4, 'big') + s + len(t).to_bytes(4, 'big') + t +
                struct.pack('<4d', *data))
    assert signing.mac_input(12345, GID, TOPIC, data) == expected
    assert signing.mac(key, 12345, GID, TOPIC, data) == \
        hmac.new(key, expected, hashlib.sha256).hexdigest()
    signer = Signer(key, GID, TOPIC, clock=lambda: 12345)
    assert signer.sign(data) == (12345, signing.mac(key, 12345, GID, TOPIC, data))


def test_the_counter_increases_even_when_the_clock_stands_or_goes_back():
    now = [100]
    signer = Signer(signing.generate_key(), GID, TOPIC, clock=lambda: now[0])
    assert [signer.next_counter() for _ in range(3)] == [100, 101, 102]
    now[0] = 50
    assert signer.next_counter() == 103
    now[0] = 1000
    assert signer.next_counter() == 1000


def test_genuine_commands_verify_in_order_and_each_once():
    key = signing.generate_key()
    signer, verifier = Signer(key, GID, TOPIC), Verifier([key], TOPIC)
    for k in range(5):
        lab, data = signed(signer, [0.01 * k] * 4)
        why, counter = verifier.check(lab, data)
        assert why is None
        verifier.obeyed(counter)
        assert verifier.check(lab, data) == (Rejection.REPLAY, counter)   # the same again
    assert verifier.rejected == {Rejection.BAD_MAC: 0, Rejection.REPLAY: 5,
                                 Rejection.UNSIGNED: 0}
    assert verifier.verified_by == [5]


def test_a_command_verified_but_not_obeyed_does_not_move_the_replay_bound():
    key = signing.generate_key()
    signer, verifier = Signer(key, GID, TOPIC), Verifier([key], TOPIC)
    first, second = signed(signer, [0.0] * 4), signed(signer, [0.1] * 4)
    assert verifier.check(*second)[0] is None          # checked, not obeyed
    why, counter = verifier.check(*first)
    assert why is None
    verifier.obeyed(counter)
    assert verifier.check(*second)[0] is None


def test_forgeries_are_bad_macs():
    key = signing.generate_key()
    signer, verifier = Signer(key, GID, TOPIC), Verifier([key], TOPIC)
    lab, data = signed(signer, [0.1, 0.2, 0.3, 0.4])
    c = int(lab[1].split('=')[1])
    cases = {
        'data changed (copied layout)': (lab, [5.0] * 4),
        'one bit of the data': (lab, [0.1, 0.2, 0.3, struct.unpack(
            '<d', (struct.unpack('<Q', struct.pack('<d', 0.4))[0] ^ 1).to_bytes(8, 'little')
        )[0]]),
        'counter raised': (labels(GID, c + 1, lab[2].split('=')[1]), data),
        'other sender': (labels('ff.ff', c, lab[2].split('=')[1]), data),
        'other key': (signed(Signer(signing.generate_key(), GID, TOPIC), data)[0], data),
        'truncated mac': (lab[:2] + [lab[2][:-2]], data),
        'uppercase mac': (lab[:2] + ['hmac-sha256=' + lab[2].split('=')[1].upper()], data),
        'non-ascii mac': (lab[:2] + ['hmac-sha256=' + 'é' * 64], data),
        'empty mac': (lab[:2] + ['hmac-sha256='], data),
    }
    for name, (bad_labels, bad_data) in cases.items():
        assert verifier.check(bad_labels, bad_data)[0] is Rejection.BAD_MAC, name
    # for another arm (topic) with the same key
    assert Verifier([key], '/arm2/joint_velocity_commands').check(lab, data)[0] is \
        Rejection.BAD_MAC
    assert verifier.check(lab, data)[0] is None        # the genuine one still verifies


def test_missing_or_unreadable_signatures_are_unsigned():
    verifier = Verifier([signing.generate_key()], TOPIC)
    for lab in ([], [f'sender={GID}'], labels(GID, 'x12', 'ab'), labels(GID, '-1', 'ab'),
                labels(GID, '', 'ab'), labels(GID, 2**64, 'ab'), labels(GID, '١٢', 'ab'),
                [f'sender={GID}', 'hmac-sha256=ab', 'counter=1']):
        assert verifier.check(lab, [0.0] * 4) == (Rejection.UNSIGNED, None), lab
    assert verifier.rejected[Rejection.UNSIGNED] == 8


def test_rotation_accepts_the_current_and_the_next_key_and_counts_each():
    old, new = signing.generate_key(), signing.generate_key()
    verifier = Verifier([old, new], TOPIC)
    for key in (old, new, new):
        why, counter = verifier.check(*signed(Signer(key, GID, TOPIC), [0.0] * 4))
        assert why is None
        verifier.obeyed(counter)
    assert verifier.verified_by == [1, 2]
    assert Verifier([new], TOPIC).check(*signed(Signer(old, GID, TOPIC), [0.0] * 4))[0] is \
        Rejection.BAD_MAC


def test_a_restarted_signer_is_newer_than_the_one_before():
    key = signing.generate_key()
    verifier = Verifier([key], TOPIC)
    before = Signer(key, 'aa', TOPIC)
    for _ in range(100):
        why, c = verifier.check(*signed(before, [0.0] * 4))
        verifier.obeyed(c)
    after = Signer(key, 'bb', TOPIC)       # a new process: a new GID, the wall clock
    assert verifier.check(*signed(after, [0.0] * 4))[0] is None


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=20),
       st.integers(0, 2**64 - 1), st.text(max_size=40))
def test_property_sign_then_verify_roundtrips(data, start, sender):
    key = b'k' * 32
    signer = Signer(key, sender, TOPIC, clock=lambda: start)
    counter, tag = signer.sign(data)
    assert counter == max(start, 1)
    verifier = Verifier([key], TOPIC)
    assert verifier.check(labels(sender, counter, tag), data) == (None, counter)


def test_a_verifier_refuses_counters_from_before_it_started():
    """An old recording replayed after a restart of the plant or gate is a replay."""
    key = signing.generate_key()
    now = 10**18
    verifier = Verifier([key], TOPIC, signing.start_bound(lambda: now))
    skew = int(signing.MAX_CLOCK_SKEW * 1e9)
    old = Signer(key, GID, TOPIC, clock=lambda: now - skew - 1)
    assert verifier.check(*signed(old, [0.0] * 4))[0] is Rejection.REPLAY
    lagging = Signer(key, GID, TOPIC, clock=lambda: now - skew + 10**9)   # clock 59 s behind
    assert verifier.check(*signed(lagging, [0.0] * 4))[0] is None
    assert signing.start_bound(lambda: 5) == 0


def test_security_keygen_writes_a_0600_key_and_keyid_checks_it(tmp_path, capsys):
    from adaptive_tracker.tools import security
    path = tmp_path / 'k'
    assert security.main(['keygen', str(path)]) == 0
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    kid = signing.key_id(signing.load_key(path))
    assert f'key id {kid}' in capsys.readouterr().out
    assert security.main(['keygen', str(path)]) == 1
    assert 'refusing to overwrite' in capsys.readouterr().err
    assert security.main(['keyid', str(path)]) == 0
    assert kid in capsys.readouterr().out
    os.chmod(path, 0o644)
    assert security.main(['keyid', str(path)]) == 1
    assert 'chmod 600' in capsys.readouterr().err
    assert security.main(['keygen', '--force', str(path)]) == 0
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert signing.key_id(signing.load_key(path)) != kid
