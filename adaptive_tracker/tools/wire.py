"""A userspace ``tc netem`` for kernels without it: delay, jitter and loss between two links.

``scripts/two_hosts netem`` uses the kernel's netem qdisc when it has one. The kernels of
some VMs (the 2-vCPU development VM's, 6.18 for Firecracker, among them) are built without
``CONFIG_NET_SCH_NETEM``; the script then runs this relay in the link's middle namespace:
it takes every Ethernet frame that arrives on one interface (an AF_PACKET socket) and sends
it out of the other after ``delay`` +- ``jitter`` (uniform, as netem draws without a
distribution table, and reordering as netem does: each frame leaves at its own time), or
drops it with probability ``loss``. Both directions, independently.

A frame whose UDP checksum was left to the hardware (veth passes such frames on with only
the pseudo-header summed) would be dropped by the receiver once re-sent from userspace, so
the relay sets the UDP checksum of IPv4 frames to 0, which RFC 768 defines as "no checksum".

On SIGTERM or SIGINT it writes its counters (frames, dropped, how late it sent them against
their scheduled time: its own timing error, which adds to the emulated delay) as JSON to
``--stats`` and exits 0. Standard library only: it runs without the venv.

    python -m adaptive_tracker.tools.wire wa wb --delay-ms 2 --jitter-ms 1 --loss 0.01
"""

import argparse
import heapq
import json
import random
import select
import signal
import socket
import struct
import sys
import time

ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4          # sll_pkttype of a frame this host sent (our own re-sends)
ETH_P_IP = 0x0800
IPPROTO_UDP = 17


def zero_udp_checksum(frame: bytearray) -> None:
    """Set the UDP checksum of an IPv4 frame (first fragment) to 0, "not computed"."""
    if len(frame) < 34 or struct.unpack_from('!H', frame, 12)[0] != ETH_P_IP:
        return
    ihl = (frame[14] & 0x0F) * 4
    frag = struct.unpack_from('!H', frame, 20)[0] & 0x1FFF
    if frame[23] != IPPROTO_UDP or frag != 0 or len(frame) < 14 + ihl + 8:
        return
    frame[14 + ihl + 6] = 0
    frame[14 + ihl + 7] = 0


def percentile(values, q: float) -> float:
    """Return the q-quantile (0..1) of ``values`` (nearest rank); nan if empty."""
    if not values:
        return float('nan')
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))]


class Wire:
    """Two AF_PACKET sockets and a schedule of frames to send."""

    def __init__(self, if_a: str, if_b: str, delay: float, jitter: float, loss: float,
                 seed=None):
        if not (0.0 <= jitter <= delay):
            raise ValueError(f'jitter must be in [0, delay]: delay {delay} s, jitter {jitter} s')
        if not 0.0 <= loss < 1.0:
            raise ValueError(f'loss must be in [0, 1): {loss}')
        self.delay, self.jitter, self.loss = delay, jitter, loss
        self.rng = random.Random(seed)
        self.socks = {}
        for name in (if_a, if_b):
            s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            s.bind((name, 0))
            s.setblocking(False)
            self.socks[name] = s
        self.peer = {self.socks[if_a].fileno(): self.socks[if_b],
                     self.socks[if_b].fileno(): self.socks[if_a]}
        self.queue = []           # (send time, sequence, socket, frame)
        self.seq = 0
        self.frames = self.dropped = self.sent = self.send_errors = 0
        self.late = []            # s: actual - scheduled send time, a sample of them
        self.stop = False

    def _take(self, fd: int) -> None:
        src = next(s for s in self.socks.values() if s.fileno() == fd)
        while True:
            try:
                data, addr = src.recvfrom(65535)
            except BlockingIOError:
                return
            if addr[2] == PACKET_OUTGOING:
                continue
            self.frames += 1
            if self.loss and self.rng.random() < self.loss:
                self.dropped += 1
                continue
            d = self.delay + (self.rng.uniform(-self.jitter, self.jitter) if self.jitter else 0)
            frame = bytearray(data)
            zero_udp_checksum(frame)
            self.seq += 1
            heapq.heappush(self.queue, (time.monotonic() + d, self.seq, self.peer[fd], frame))

    def _send_due(self) -> None:
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            t, _, dst, frame = heapq.heappop(self.queue)
            try:
                dst.send(frame)
                self.sent += 1
            except OSError:       # the other side is down: the frame is lost, as on a wire
                self.send_errors += 1
            if len(self.late) < 200_000:
                self.late.append(now - t)
            now = time.monotonic()

    def run(self) -> None:
        """Relay until :attr:`stop` is set (by a signal)."""
        # select(), not poll() or epoll(): their timeouts are whole milliseconds (rounded
        # up), which would add up to 1 ms to every frame; select() takes microseconds.
        fds = [s.fileno() for s in self.socks.values()]
        while not self.stop:
            timeout = 0.1
            if self.queue:
                timeout = max(0.0, self.queue[0][0] - time.monotonic())
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except InterruptedError:
                continue
            for fd in ready:
                self._take(fd)
            self._send_due()

    def stats(self) -> dict:
        """Return the counters and the relay's own lateness (ms)."""
        return {'delay_ms': self.delay * 1e3, 'jitter_ms': self.jitter * 1e3,
                'loss': self.loss, 'frames': self.frames, 'dropped': self.dropped,
                'sent': self.sent, 'send_errors': self.send_errors,
                'late_ms_p50': percentile(self.late, 0.5) * 1e3,
                'late_ms_p99': percentile(self.late, 0.99) * 1e3,
                'late_ms_max': max(self.late, default=float('nan')) * 1e3}


def main(argv=None) -> int:
    """Command line: relay between two interfaces until SIGTERM/SIGINT."""
    ap = argparse.ArgumentParser(prog='wire', description=__doc__.split('\n')[0])
    ap.add_argument('if_a')
    ap.add_argument('if_b')
    ap.add_argument('--delay-ms', type=float, default=0.0)
    ap.add_argument('--jitter-ms', type=float, default=0.0)
    ap.add_argument('--loss', type=float, default=0.0, help='probability, 0..1')
    ap.add_argument('--seed', type=int, default=None)
    ap.add_argument('--stats', default=None, help='write the counters here as JSON on exit')
    args = ap.parse_args(argv)
    try:
        wire = Wire(args.if_a, args.if_b, args.delay_ms * 1e-3, args.jitter_ms * 1e-3,
                    args.loss, args.seed)
    except (ValueError, OSError) as err:
        print(f'wire: {err}', file=sys.stderr)
        return 2

    def on_signal(signum, frame):
        wire.stop = True
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(f'wire: {args.if_a} <-> {args.if_b}: delay {args.delay_ms:g} ms +- '
          f'{args.jitter_ms:g} ms, loss {args.loss:.2%}', flush=True)
    wire.run()
    stats = wire.stats()
    print(f'wire: {json.dumps(stats)}', flush=True)
    if args.stats:
        with open(args.stats, 'w') as f:
            json.dump(stats, f)
    return 0


if __name__ == '__main__':
    sys.exit(main())
