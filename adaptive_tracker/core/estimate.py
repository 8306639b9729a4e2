"""The estimate file: a_hat kept across controller restarts (parameter ``estimate_file``).

A controller restarted mid-run starts from the nominal lengths and pays the adaptation
transient again (about 1 mm on the paper's circle, docs/results.md). With ``estimate_file``
set, the node writes its a_hat every ``WRITE_PERIOD`` s and on shutdown, and at start-up
takes the file's estimate instead of the nominal one, if the file is whole and was written
for the same robot model.

Format: one JSON object, ``{"format": FORMAT, "robot": <fingerprint>, "a_hat": [...],
"written": <unix time>, "sha256": <of the canonical JSON of the other fields>}``, and, when
the tip filter learns the sensor's calibration (issue 25), ``"calibration": {"rotation":
[[...]], "stamp_error": <s>}``: the sensor frame's rotation in the base (m x m) and the
stamp error, from which a restart's filter starts (``TipFilter.seed``).

* Written atomically (:func:`write_estimate`): to a temporary file in the same directory,
  flushed and fsync'ed, renamed over the old file, and the directory fsync'ed. A reader
  sees the old file or the new one, never a half-written one; a crash (or a full disk)
  during the write leaves the old file.
* Read strictly (:func:`read_estimate`): a file that does not parse, lacks a field, fails
  its checksum, was written for another robot (:func:`robot_fingerprint`: the model's
  kinematic description, joint and parameter names, nominal lengths), has the wrong length
  or non-finite entries is refused as a whole with the reason (:class:`EstimateRefused`);
  the caller warns and starts from nominal. Nothing is taken from a refused file.

:class:`EstimateWriter` does the writes on a thread of its own, so a slow or full disk never
delays a control tick; its first failure (``ENOSPC``, a read-only directory, ...) is kept in
:attr:`EstimateWriter.error` and it writes nothing more. No ROS here.
"""

import hashlib
import json
import math
import os
from pathlib import Path
import tempfile
import threading
import time
from typing import Any, Callable, Dict, NamedTuple, Optional, Sequence, Tuple

import numpy as np

FORMAT = 'adaptive_tracker.estimate/1'
WRITE_PERIOD = 5.0     # s between writes while tracking


class EstimateRefused(ValueError):
    """The estimate file cannot be used; the message says why."""


def robot_fingerprint(description: Dict[str, Any]) -> str:
    """Return the sha256 hex digest of a robot model's description (a JSON-able dict).

    The node passes what its law's model is built from: the robot's name and source, the
    kinematic table (or the URDF text), joint and parameter names and the nominal lengths;
    any change gives another fingerprint, so an estimate is used only by the model it was
    estimated for.
    """
    text = json.dumps(description, sort_keys=True, separators=(',', ':'), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def _checksum(payload: Dict[str, Any]) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(',', ':'))
    return hashlib.sha256(text.encode()).hexdigest()


class Calibration(NamedTuple):
    """The sensor's calibration kept in the file.

    rotation: m x m, the sensor frame's axes in the base; stamp_error: s.
    """

    rotation: Tuple[Tuple[float, ...], ...]
    stamp_error: float


def check_calibration(cal) -> Calibration:
    """Return ``cal`` (a Calibration or its JSON dict) checked; raise ValueError why not.

    A rotation is a square matrix of 2 or 3 rows, orthonormal to 1e-6 with determinant +1.
    """
    if isinstance(cal, dict):
        if set(cal) != {'rotation', 'stamp_error'}:
            raise ValueError(f'calibration needs rotation and stamp_error, got {sorted(cal)}')
        cal = Calibration(cal['rotation'], cal['stamp_error'])
    R, d = cal.rotation, cal.stamp_error
    try:
        rows = [[float(v) for v in row] for row in R]
    except (TypeError, ValueError):
        raise ValueError('calibration rotation is not a matrix of numbers') from None
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d):
        raise ValueError(f'calibration stamp_error must be a finite number, got {d!r}')
    m = len(rows)
    if m not in (2, 3) or any(len(r) != m for r in rows) or \
            not all(math.isfinite(v) for r in rows for v in r):
        raise ValueError('calibration rotation must be a finite 2 x 2 or 3 x 3 matrix')
    M = np.array(rows)
    if np.max(np.abs(M.T @ M - np.eye(m))) > 1e-6:
        raise ValueError('calibration rotation is not orthonormal')
    if np.linalg.det(M) < 0.0:
        raise ValueError('calibration rotation is a reflection (determinant -1)')
    return Calibration(tuple(tuple(r) for r in rows), float(d))


def encode_estimate(a_hat: Sequence[float], fingerprint: str,
                    written: Optional[float] = None,
                    calibration: Optional[Calibration] = None) -> bytes:
    """Return the file's bytes for ``a_hat`` (m) estimated on the robot ``fingerprint``.

    ``calibration``: the sensor's, kept too while the tip filter learns it.
    """
    a = [float(v) for v in a_hat]
    if not a or not all(math.isfinite(v) for v in a):
        raise ValueError(f'a_hat must be a non-empty list of finite numbers, got {a}')
    payload = {'format': FORMAT, 'robot': fingerprint, 'a_hat': a,
               'written': time.time() if written is None else float(written)}
    if calibration is not None:
        cal = check_calibration(calibration)
        payload['calibration'] = {'rotation': [list(r) for r in cal.rotation],
                                  'stamp_error': cal.stamp_error}
    payload['sha256'] = _checksum(payload)
    return (json.dumps(payload, indent=1) + '\n').encode()


def write_estimate(path: Path, a_hat: Sequence[float], fingerprint: str,
                   calibration: Optional[Calibration] = None) -> None:
    """Write the estimate file atomically (tmp + fsync + rename + directory fsync).

    Raises OSError (a full disk: ``ENOSPC``) with the temporary file removed and the old
    file, if any, untouched.
    """
    path = Path(path)
    data = encode_estimate(a_hat, fingerprint, calibration=calibration)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def read_estimate(path: Path, fingerprint: str, n: int) -> Optional[list]:
    """Return a_hat (n lengths, m) from the estimate file; None if there is no file.

    Raises EstimateRefused naming the reason for a file that is not whole, not this
    format, not for this robot (``fingerprint``) or not n finite numbers.
    """
    stored = read_estimate_file(path, fingerprint, n)
    return None if stored is None else stored[0]


def read_estimate_file(path: Path, fingerprint: str,
                       n: int) -> Optional[Tuple[list, Optional[Calibration]]]:
    """Return (a_hat, calibration or None) from the estimate file; None if there is none.

    As :func:`read_estimate`; a calibration that is not a rotation and a finite stamp
    error refuses the whole file too.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as err:
        raise EstimateRefused(f'{path}: cannot read: {err}') from None
    try:
        data = json.loads(raw.decode())
    except (UnicodeDecodeError, ValueError) as err:
        raise EstimateRefused(f'{path}: not valid JSON (truncated or corrupt): {err}') from None
    if not isinstance(data, dict):
        raise EstimateRefused(f'{path}: not a JSON object')
    missing = [k for k in ('format', 'robot', 'a_hat', 'written', 'sha256') if k not in data]
    if missing:
        raise EstimateRefused(f'{path}: missing {", ".join(missing)}')
    if data['format'] != FORMAT:
        raise EstimateRefused(f'{path}: format {data["format"]!r}, expected {FORMAT!r}')
    payload = {k: v for k, v in data.items() if k != 'sha256'}
    if _checksum(payload) != data['sha256']:
        raise EstimateRefused(f'{path}: checksum mismatch (the file was altered or corrupted)')
    if data['robot'] != fingerprint:
        raise EstimateRefused(f'{path}: written for another robot model (fingerprint '
                              f'{str(data["robot"])[:12]}..., this one {fingerprint[:12]}...)')
    a = data['a_hat']
    if not isinstance(a, list) or len(a) != n:
        raise EstimateRefused(f'{path}: a_hat has {len(a) if isinstance(a, list) else "no"} '
                              f'entries, the robot has {n} parameters')
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in a):
        raise EstimateRefused(f'{path}: a_hat has non-finite or non-numeric entries')
    cal = data.get('calibration')
    if cal is not None:
        try:
            cal = check_calibration(cal)
        except (ValueError, TypeError) as err:
            raise EstimateRefused(f'{path}: {err}') from None
    return [float(v) for v in a], cal


class EstimateWriter:
    """Write the estimate file off the caller's thread; stop at the first failure.

    :meth:`submit` hands over the newest a_hat (an older one not yet written is replaced);
    :meth:`close` writes the last one on the caller's thread and joins. ``write`` is
    :func:`write_estimate` unless a test injects another (a disk that fills).
    """

    def __init__(self, path: Path, fingerprint: str,
                 write: Callable[[Path, Sequence[float], str], None] = write_estimate):
        self.path = Path(path)
        self.fingerprint = fingerprint
        self._write = write
        self.error: Optional[str] = None
        self.writes = 0
        self._pending: Optional[list] = None
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name='estimate_writer', daemon=True)
        self._thread.start()

    def submit(self, a_hat: Sequence[float], calibration: Optional[Calibration] = None) -> None:
        """Queue ``a_hat`` (and ``calibration``) for writing (no-op after a failure or close)."""
        with self._cond:
            if self.error is None and not self._closed:
                self._pending = (list(a_hat), calibration)
                self._cond.notify()

    def _write_one(self, item) -> None:
        a, cal = item
        try:
            if cal is None:
                self._write(self.path, a, self.fingerprint)
            else:
                self._write(self.path, a, self.fingerprint, calibration=cal)
            self.writes += 1
        except (OSError, ValueError) as err:
            self.error = f'writing {self.path} failed: {err}; stopped writing'

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                a, self._pending = self._pending, None
            if self.error is None:
                self._write_one(a)

    def close(self, last: Optional[Sequence[float]] = None, timeout: float = 5.0,
              calibration: Optional[Calibration] = None) -> None:
        """Stop the thread; write ``last`` (if given and no failure so far) synchronously."""
        with self._cond:
            self._closed = True
            self._pending = None
            self._cond.notify()
        self._thread.join(timeout)
        if last is not None and self.error is None:
            self._write_one((list(last), calibration))
