"""Authenticated joint velocity commands: an HMAC-SHA256 and a counter in the layout's labels.

ROS-free (the nodes translate; README, "Signed commands"). The cryptography is the standard
library's :mod:`hmac` and :mod:`hashlib`; nothing here is written by hand but the framing.

A signed command is a plain ``std_msgs/Float64MultiArray``: ``data`` as before, and three
layout dimensions whose labels carry the signature. A JointGroupVelocityController reads only
``data``; the extra dimensions have size 1, so the layout still describes ``n`` elements.

====  ==========================  ====  ======
dim   label                       size  stride
====  ==========================  ====  ======
0     ``sender=<GID hex>``        n     n
1     ``counter=<decimal>``       1     1
2     ``hmac-sha256=<64 hex>``    1     1
====  ==========================  ====  ======

The MAC is HMAC-SHA256 with the shared key over :func:`mac_input`: a version tag, the
counter (8 bytes, big-endian), the sender, the topic (so a command for one arm is not obeyed
by another that holds the same key) and the data (IEEE doubles, little-endian). The counter is
:meth:`Signer.next_counter`: nanoseconds of the wall clock, at least one more than the last,
so it increases across a restart of the controller as long as the clock does not go back.

The arm's side (:class:`Verifier`) obeys a command only if its MAC verifies with one of its
keys (the current one, or ``command_key_file_next`` during a rotation) and its counter is
newer than that of the last command it obeyed; otherwise the command is rejected for one
:class:`Rejection`: ``bad_mac``, ``replay`` or ``unsigned``.
"""

import enum
import hashlib
import hmac
import os
from pathlib import Path
import secrets
import stat
import struct
import time
from typing import Callable, Optional, Sequence, Tuple

SENDER = 'sender='
COUNTER = 'counter='
MAC = 'hmac-sha256='
VERSION = b'adaptive_tracker command v1\x00'
KEY_BYTES = 32            # what keygen writes: 256 bits, HMAC-SHA256's block-size-safe length
MIN_KEY_BYTES = 16        # shorter keys are refused
MAX_COUNTER = 2**64 - 1
#: s: a verifier refuses, as replays, counters from more than this before it started (the
#: nodes' :func:`start_bound`): the replay bound is in memory, and without this a recording
#: of old commands could be replayed after a restart of the plant or the gate. It is also
#: how far the controller's clock may lag the verifier's.
MAX_CLOCK_SKEW = 60.0


class KeyFileError(ValueError):
    """A key file cannot be used; the message says which file and why."""


class Rejection(enum.Enum):
    """Why a command was not obeyed (the diagnostics key is ``rejected.command.<value>``)."""

    BAD_MAC = 'bad_mac'       # signed, but not with a key the arm holds, or altered
    REPLAY = 'replay'         # genuine, but not newer than the last command obeyed
    UNSIGNED = 'unsigned'     # no counter or MAC in the layout (or not readable as such)


# ------------------------------------------------------------------------ keys
def generate_key() -> bytes:
    """Return a fresh random key of :data:`KEY_BYTES` bytes (``secrets``, the OS's CSPRNG)."""
    return secrets.token_bytes(KEY_BYTES)


def write_key(path, key: Optional[bytes] = None, overwrite: bool = False) -> bytes:
    """Write ``key`` (a new one by default) to ``path`` as hex, mode 0600; return it.

    The file is created with mode 0600 from the start (never readable by others, not even
    for an instant); an existing file is refused unless ``overwrite``.
    """
    key = generate_key() if key is None else key
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f'{path} exists; refusing to overwrite a key') from None
    except OSError as err:
        raise KeyFileError(f'{path}: {err.strerror}') from None
    with os.fdopen(fd, 'w') as f:
        os.fchmod(f.fileno(), 0o600)      # an existing file (overwrite) keeps its old mode
        f.write(key.hex() + '\n')
    return key


def load_key(path) -> bytes:
    """Return the key in ``path`` (hex text), refusing a file group or others can read.

    As ssh refuses a private key whose mode gives group or others any access, so does this
    (mode & 0o077): whoever can read the key can command the arm.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as err:
        raise KeyFileError(f'{path}: {err.strerror}') from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f'{path} is not a regular file')
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise KeyFileError(
            f'{path} has mode {mode:04o}: group or others can access it, so anyone with an '
            f'account here could command the arm; refused, as ssh refuses such a key. '
            f'Run: chmod 600 {path}')
    try:
        text = path.read_text().strip()
    except (OSError, UnicodeDecodeError) as err:
        raise KeyFileError(f'{path}: {getattr(err, "strerror", None) or err}') from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(f'{path} does not hold a hex key (python -m '
                           'adaptive_tracker.tools.security keygen FILE writes one)') from None
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f'{path} holds a {len(key)}-byte key; at least {MIN_KEY_BYTES} '
                           f'bytes are needed ({KEY_BYTES} from keygen)')
    return key


def key_id(key: bytes) -> str:
    """Return a short public name of ``key`` (8 hex digits of a hash), for logs and diagnostics.

    It tells two deployed keys apart without revealing them.
    """
    return hashlib.sha256(b'adaptive_tracker key id\x00' + key).hexdigest()[:8]


# ------------------------------------------------------------------------ the MAC
def mac_input(counter: int, sender: str, topic: str, data: Sequence[float]) -> bytes:
    """Return the bytes the MAC is computed over (documented in the module docstring)."""
    s, t = sender.encode(), topic.encode()
    return b''.join((VERSION, struct.pack('>QI', counter, len(s)), s,
                     struct.pack('>I', len(t)), t, struct.pack(f'<{len(data)}d', *data)))


def mac(key: bytes, counter: int, sender: str, topic: str, data: Sequence[float]) -> str:
    """Return the HMAC-SHA256 (hex) of a command."""
    return hmac.new(key, mac_input(counter, sender, topic, data), hashlib.sha256).hexdigest()


def wall_clock_ns() -> int:
    """Return the wall clock in ns (the counter's source: it survives a restart)."""
    return time.time_ns()


def start_bound(clock: Callable[[], int] = wall_clock_ns) -> int:
    """Return the replay bound a verifier starts with: now less :data:`MAX_CLOCK_SKEW`."""
    return max(0, clock() - int(MAX_CLOCK_SKEW * 1e9))


class Signer:
    """The commander's side: a counter and the MAC for each command.

    Parameters
    ----------
    key : bytes
        The shared key.
    sender, topic : str
        This publisher's GID (hex) and its fully qualified topic; both enter every MAC.
    clock : callable
        Returns ns; the counter is at least this, and at least one more than the last.
    """

    def __init__(self, key: bytes, sender: str, topic: str,
                 clock: Callable[[], int] = wall_clock_ns):
        self.key_id = key_id(key)
        self.sender, self.topic = sender, topic
        self._clock = clock
        self._last = 0
        s, t = sender.encode(), topic.encode()
        self._head = VERSION           # the constant parts, packed once
        self._mid = struct.pack('>I', len(s)) + s + struct.pack('>I', len(t)) + t
        self._hmac = hmac.new(key, digestmod=hashlib.sha256)   # copied per command

    def next_counter(self) -> int:
        """Return a counter newer than every one before (wall clock ns, strictly increasing)."""
        c = max(self._last + 1, self._clock())
        self._last = c
        return c

    def sign(self, data: Sequence[float]) -> Tuple[int, str]:
        """Return (counter, MAC hex) for a command with ``data``."""
        c = self.next_counter()
        h = self._hmac.copy()
        h.update(self._head + struct.pack('>Q', c) + self._mid +
                 struct.pack(f'<{len(data)}d', *data))
        return c, h.hexdigest()


def parse_labels(labels: Sequence[str]) -> Tuple[Optional[str], Optional[int], Optional[str]]:
    """Return (sender, counter, MAC) from the layout labels; None for each one missing."""
    sender = counter = tag = None
    if labels and labels[0].startswith(SENDER):
        sender = labels[0][len(SENDER):]
    if len(labels) >= 3 and labels[1].startswith(COUNTER) and labels[2].startswith(MAC):
        text = labels[1][len(COUNTER):]
        if text.isdigit() and text.isascii() and len(text) <= 20:
            value = int(text)
            if value <= MAX_COUNTER:
                counter = value
        tag = labels[2][len(MAC):]
    return sender, counter, tag


class Verifier:
    """The arm's side: a command is obeyed only if its MAC verifies and its counter is newer.

    Parameters
    ----------
    keys : sequence of bytes
        The current key, then (during a rotation) the next one; a MAC under either verifies.
    topic : str
        The fully qualified topic the commands arrive on (it enters the MAC).
    not_before : int
        The replay bound to start with: a counter must exceed it (the nodes pass
        :func:`start_bound`; 0 accepts any counter first).

    :meth:`check` decides without changing anything; :meth:`obeyed` records the counter of a
    command that was then obeyed (the one-commander rule may still ignore a verified one, and
    an ignored command must not move the replay bound). :attr:`rejected` counts per reason and
    :attr:`verified_by` per key (0: current, 1: next), so a rotation can be seen to be done.
    """

    def __init__(self, keys: Sequence[bytes], topic: str, not_before: int = 0):
        if not keys:
            raise ValueError('a Verifier needs at least one key')
        self.keys = tuple(keys)
        self.key_ids = tuple(key_id(k) for k in self.keys)
        self.topic = topic
        self._hmacs = tuple(hmac.new(k, digestmod=hashlib.sha256) for k in self.keys)
        t = topic.encode()
        self._tail = struct.pack('>I', len(t)) + t
        self.last_counter = not_before
        self.rejected = {r: 0 for r in Rejection}
        self.verified_by = [0] * len(self.keys)

    def check(self, labels: Sequence[str], data: Sequence[float]
              ) -> Tuple[Optional[Rejection], Optional[int]]:
        """Return (None, counter) for a command to obey, or (the rejection, counter or None).

        The MAC is compared with :func:`hmac.compare_digest` (constant time). A replay is
        recognised after the MAC verifies: an altered counter is a bad MAC.
        """
        sender, counter, tag = parse_labels(labels)
        if counter is None or tag is None:
            return self._reject(Rejection.UNSIGNED), None
        s = (sender or '').encode()
        body = (VERSION + struct.pack('>QI', counter, len(s)) + s + self._tail +
                struct.pack(f'<{len(data)}d', *data))
        # compare_digest takes ASCII str only (TypeError otherwise): a forged label must
        # not raise in the node's callback
        k = self._key_of(body, tag) if tag.isascii() else None
        if k is None:
            return self._reject(Rejection.BAD_MAC), counter
        if counter <= self.last_counter:
            return self._reject(Rejection.REPLAY), counter
        self.verified_by[k] += 1
        return None, counter

    def _key_of(self, body: bytes, tag: str) -> Optional[int]:
        """Return the index of the key whose MAC of ``body`` is ``tag``, or None."""
        for k, base in enumerate(self._hmacs):
            h = base.copy()
            h.update(body)
            if hmac.compare_digest(h.hexdigest(), tag):
                return k
        return None

    def obeyed(self, counter: int) -> None:
        """Record that the command with ``counter`` (verified by :meth:`check`) was obeyed."""
        if counter > self.last_counter:
            self.last_counter = counter

    def _reject(self, why: Rejection) -> Rejection:
        self.rejected[why] += 1
        return why
