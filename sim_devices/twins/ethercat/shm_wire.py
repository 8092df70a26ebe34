"""Shared-memory wire between ``SimMaster`` (control process) and a line of ``CspSlaveTwin`` (simulation).

The simulation process owns the block (``ShmWireHost``) and calls ``service()`` once per cycle,
before the twins' ``cycle()``; the control process attaches (``ShmWireClient``) and hands the
client to ``SimMaster``. One block carries the whole line: N slots, one per slave in line order,
each with its own process image, AL request/status and mailbox. Per-tick calls never block:
``send`` and ``receive`` each copy one small region under a sequence lock (the writer makes the
sequence odd, writes, makes it even; the reader retries if the sequence was odd or changed). A
frame is one unit for the line: every slot's outputs go under one sequence, and the host
publishes every slot's inputs and AL status under another, so the master never sees half a frame.
Set-up calls (AL state, SDO) post a request with a new sequence number in the slave's slot and
poll for the answer with a named timeout.

Block layout (little-endian; N slaves; ``block_size(N)`` bytes)::

    off                 type       field                                     writer
    0                   4s         magic b"HECW"                             host, once
    4                   u32        layout version (2)                        host, once
    8                   u32        N, slaves on the line                     host, once
    12                  u32        block size                                host, once
    OUT = 64            u32        out_seq (odd while writing)               client  \\ one frame's
    OUT + 4 + 7k        u8, 6s     slave k: outputs length (0 = none), image client  / outputs
    IN                  u32        in_seq (odd while writing)                host    \\ the line's
    IN + 4              u32        host_cycle (services so far)              host     | inputs and
    IN + 8 + 16k        u16, u16   slave k: AL status (| error 0x10), code   host     | status
    IN + 12 + 16k       u32        slave k: al_ack_seq (last request done)   host     |
    IN + 16 + 16k       u8, u8     slave k: connected, its working counter   host     |
    IN + 18 + 16k       6s         slave k: inputs image                     host    /
    SLOT(k) + 0         u32, u32   vendor id, product code                   host, once
    SLOT(k) + 8         32s        slave name, NUL padded                    host, once
    SLOT(k) + 40        u32, u32   al_req_seq, al_req_state (incl. ACK)      client
    SLOT(k) + 48        u32        mbx_req_seq                               client  \\ mailbox
    SLOT(k) + 52        u8, u8, u16, u32   op (1 upload, 2 download), subindex, index, length
    SLOT(k) + 60        256s       data                                      client  /
    SLOT(k) + 320       u32        mbx_resp_seq (= request answered)         host    \\ mailbox
    SLOT(k) + 324       u32, u32   abort code (0 = ok), data length          host     | response
    SLOT(k) + 332       256s       data                                      host    /

with IN = 64 + align8(4 + 7N) and SLOT(k) = align64(IN + 8 + 16N) + 640 k. A one-slave line is the
block the single-slave wire used to be, with this layout.

The lock relies on stores becoming visible in program order (x86-64 TSO); the sequence fields
are 4-byte aligned. Only the host unlinks the block: the client attaches without registering it
with multiprocessing's resource tracker, which would otherwise unlink it when the control
process exits (CPython gh-82300, fixed by ``track=False`` in 3.13).

Decisions taken here:

* Each slave publishes its own working counter contribution; the client sums those of the slaves
  the master numbered at ``config_init`` (``slave_count``), so a slave missing then and back later
  is not counted, as an unmapped slave adds nothing to a real frame.
* ``slave_count`` numbers the slaves that are connected in line order (as ``LocalWire`` does).
* ``send`` refuses outputs other than 0 or the twin's own outputs size per slave (6 bytes with this
  rig's mapping, more with a fixed one: the host writes each twin's sizes into its slot), so a wrong
  size fails in the control process, not in the host; each image travels with its length (at most
  ``IMAGE_MAX`` bytes), as the host's inputs do.
* The host ignores AL requests in a service whose outputs it found torn: a request may follow
  those outputs (the master sends valid outputs before it requests OP).
"""
from __future__ import annotations

import os
import secrets
import struct
import sys
import threading
import time
from collections.abc import Sequence
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory
from typing import Any, Callable

from drivers.ethercat import protocol as ecat
from sim_devices.twins.ethercat.local_wire import as_line
from sim_devices.twins.ethercat.slave import CspSlaveTwin

MAGIC = b"HECW"
LAYOUT_VERSION = 3  # 3: images of up to IMAGE_MAX bytes with their lengths (fixed PDO mappings)
IMAGE_MAX = 64  # bytes of outputs or inputs per slave the block carries
MAX_SLAVES = 64  # a bound on the block's size; far more than a rig's line
MAILBOX_DATA_MAX = 256
#: the writer's critical section is a few hundred ns, but the writer can be preempted inside it
#: for milliseconds; the reader then keeps the last consistent inputs (as a lost frame would)
#: rather than spin, since it runs in the control loop
SEQLOCK_RETRIES = 50
POLL_INTERVAL_S = 0.0002  # set-up calls only
DEFAULT_STALE_TIMEOUT_S = 0.25  # no host service for this long = no frame comes back
OP_SDO_UPLOAD = 1
OP_SDO_DOWNLOAD = 2
OP_REGISTER_WRITE = 3  # an ESC register write (index = address): FPWR on a real line, the mailbox slot here

_HEADER = struct.Struct("<4sIII")
_OUT = 64
_OUT_SLOT = struct.Struct(f"<B{IMAGE_MAX}s")
_IN_SLOT = struct.Struct(f"<HHIBBB{IMAGE_MAX}s")  # ..., wkc, inputs length, inputs
_SLOT_SIZE = 640
_ID = struct.Struct("<II32s")
_AL_REQ = 40
_MBX_REQ_SEQ = 48
_MBX_REQ = struct.Struct("<BBHI")
_MBX_REQ_OFF = 52
_MBX_DATA_REQ = 60
_MBX_RESP_SEQ = 320
_MBX_RESP = struct.Struct("<II")
_MBX_RESP_OFF = 324
_MBX_DATA_RESP = 332
_SIZES = struct.Struct("<HH")  # the twin's outputs and inputs sizes, bytes
_SIZES_OFF = 592
_U32 = struct.Struct("<I")
_U32_MASK = 0xFFFFFFFF
_REGISTER_LOCK = threading.Lock()


def _align(value: int, to: int) -> int:
    return -(-value // to) * to


class _Layout:
    """Offsets and structs of a block for N slaves (module docstring)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.out_body = struct.Struct("<" + _OUT_SLOT.format[1:] * n)
        self.inp = _OUT + _align(4 + self.out_body.size, 8)
        self.in_body = struct.Struct("<I" + _IN_SLOT.format[1:] * n)
        self.slots = _align(self.inp + 4 + self.in_body.size, 64)
        self.size = self.slots + _SLOT_SIZE * n

    def slot(self, k: int) -> int:
        return self.slots + _SLOT_SIZE * k


def block_size(slaves: int) -> int:
    """Size in bytes of the block for a line of ``slaves`` (1..MAX_SLAVES).

    Raises:
        ValueError: A count out of range.
    """
    if not (isinstance(slaves, int) and 1 <= slaves <= MAX_SLAVES):
        raise ValueError(f"slaves = {slaves!r}: expected 1..{MAX_SLAVES}")
    return _Layout(slaves).size


class ShmWireHost:
    """The simulation side: owns the block and serves the line of twins from it."""

    def __init__(self, twins: CspSlaveTwin | Sequence[CspSlaveTwin], name: str | None = None) -> None:
        """Create the block.

        Args:
            twins: The slave to serve, or the slaves in line order (1..MAX_SLAVES).
            name: Shared-memory name; None lets the OS choose (read it from ``.name``).

        Raises:
            ValueError: An empty or too long line, or not twins (see ``as_line``).
            FileExistsError: If a block with that name exists.
        """
        self._twins = as_line(twins)
        if len(self._twins) > MAX_SLAVES:
            raise ValueError(f"a line of {len(self._twins)} slaves: expected at most {MAX_SLAVES}")
        for k, twin in enumerate(self._twins):
            if max(twin.rx_size, twin.tx_size) > IMAGE_MAX:
                raise ValueError(f"slave {k + 1}: a process image of {twin.rx_size}/{twin.tx_size} bytes: expected at most "
                                 f"{IMAGE_MAX} each way (the block's room per slave)")
        self._layout = layout = _Layout(len(self._twins))
        if name is None:
            # named like the runtime's rings (HIL_SHM_PREFIX, default "hil"): whose block it is shows
            name = f"{os.environ.get('HIL_SHM_PREFIX', 'hil')}-wire-{secrets.token_hex(6)}"
        self._shm: SharedMemory | None = SharedMemory(name=name, create=True, size=layout.size)
        self.name = self._shm.name
        buf = self._shm.buf
        buf[: layout.size] = bytes(layout.size)
        _HEADER.pack_into(buf, 0, MAGIC, LAYOUT_VERSION, layout.n, layout.size)
        for k, twin in enumerate(self._twins):
            twin_name, vendor, product = twin.identity
            _ID.pack_into(buf, layout.slot(k), vendor, product, twin_name.encode("ascii"))
            _SIZES.pack_into(buf, layout.slot(k) + _SIZES_OFF, twin.rx_size, twin.tx_size)
        self._cycle = 0
        self._in_seq = 0
        self._out_seq_seen = 0
        self._al_seq_seen = [0] * layout.n
        self._mbx_seq_seen = [0] * layout.n
        self._publish()

    @property
    def twins(self) -> tuple[CspSlaveTwin, ...]:
        """The twins served, in line order."""
        return self._twins

    def service(self) -> None:
        """Take the newest outputs, apply the pending AL and mailbox requests, publish inputs.

        Raises:
            ValueError: After ``close()``.
        """
        if self._shm is None:
            raise ValueError("ShmWireHost.service() after close()")
        buf, layout = self._shm.buf, self._layout
        # outputs first: the client sends them before it requests OP, as frames arrive on a line
        seq = _U32.unpack_from(buf, _OUT)[0]
        torn = bool(seq & 1)
        if seq != self._out_seq_seen and not torn:
            body = layout.out_body.unpack_from(buf, _OUT + 4)
            torn = _U32.unpack_from(buf, _OUT)[0] != seq
            if not torn:
                for k, twin in enumerate(self._twins):
                    length, image = body[2 * k], body[2 * k + 1]
                    if length == twin.rx_size:
                        twin.pd_write(image[:length])
                self._out_seq_seen = seq
        for k, twin in enumerate(self._twins):
            slot = layout.slot(k)
            al_seq, al_state = _U32.unpack_from(buf, slot + _AL_REQ)[0], _U32.unpack_from(buf, slot + _AL_REQ + 4)[0]
            if al_seq != self._al_seq_seen[k] and not torn:  # torn: a request may follow those outputs
                twin.al_request(al_state)
                self._al_seq_seen[k] = al_seq
            mbx_seq = _U32.unpack_from(buf, slot + _MBX_REQ_SEQ)[0]
            if mbx_seq != self._mbx_seq_seen[k]:
                if self._serve_mailbox(buf, slot, twin):
                    _store_u32(buf, slot + _MBX_RESP_SEQ, mbx_seq)
                self._mbx_seq_seen[k] = mbx_seq
        self._cycle = (self._cycle + 1) & _U32_MASK
        self._publish()

    @staticmethod
    def _serve_mailbox(buf: memoryview, slot: int, twin: CspSlaveTwin) -> bool:
        op, subindex, index, length = _MBX_REQ.unpack_from(buf, slot + _MBX_REQ_OFF)
        data = b""
        if not twin.connected:
            return False  # no reply: the client times out
        if op == OP_SDO_UPLOAD:
            abort, data = twin.sdo_read(index, subindex)
        elif op == OP_SDO_DOWNLOAD:
            start = slot + _MBX_DATA_REQ
            abort = twin.sdo_write(index, subindex, bytes(buf[start : start + min(length, MAILBOX_DATA_MAX)]))
        elif op == OP_REGISTER_WRITE:
            start = slot + _MBX_DATA_REQ
            abort = twin.register_write(index, bytes(buf[start : start + min(length, MAILBOX_DATA_MAX)]))
        else:
            abort = ecat.SDO_ABORT_UNKNOWN_COMMAND
        data = data[:MAILBOX_DATA_MAX]
        _MBX_RESP.pack_into(buf, slot + _MBX_RESP_OFF, abort, len(data))
        buf[slot + _MBX_DATA_RESP : slot + _MBX_DATA_RESP + len(data)] = data
        return True

    def _publish(self) -> None:
        assert self._shm is not None
        buf, layout = self._shm.buf, self._layout
        values: list[Any] = [self._cycle]
        for k, twin in enumerate(self._twins):
            wkc, inputs = twin.pd_read()
            al_state, al_status = twin.al_status
            values += (al_state, al_status, self._al_seq_seen[k], twin.connected, wkc, len(inputs), inputs)
        self._in_seq = (self._in_seq + 1) & _U32_MASK
        _store_u32(buf, layout.inp, self._in_seq)  # odd: writing
        layout.in_body.pack_into(buf, layout.inp + 4, *values)
        self._in_seq = (self._in_seq + 1) & _U32_MASK
        _store_u32(buf, layout.inp, self._in_seq)

    def close(self) -> None:
        """Close and unlink the block. Idempotent."""
        if self._shm is not None:
            shm, self._shm = self._shm, None
            shm.close()
            shm.unlink()


def _store_u32(buf: memoryview, offset: int, value: int) -> None:
    """One aligned 4-byte store: struct.pack_into zeroes its target first, which a reader could see."""
    buf[offset : offset + 4].cast("I")[0] = value


def _attach_untracked(name: str) -> SharedMemory:
    if sys.version_info >= (3, 13):
        return SharedMemory(name=name, track=False)  # type: ignore[call-arg]
    original: Callable[[str, str], Any] = resource_tracker.register

    def register(rname: str, rtype: str) -> Any:
        return None if rtype == "shared_memory" else original(rname, rtype)

    with _REGISTER_LOCK:
        resource_tracker.register = register  # type: ignore[assignment]
        try:
            return SharedMemory(name=name)
        finally:
            resource_tracker.register = original  # type: ignore[assignment]


class ShmWireClient:
    """The control-process side of the block; a ``Wire`` for ``SimMaster``."""

    def __init__(self, name: str, *, stale_timeout_s: float = DEFAULT_STALE_TIMEOUT_S) -> None:
        """Attach to a block created by ``ShmWireHost``.

        Args:
            name: The host's ``.name``.
            stale_timeout_s: Without a host service for this long, ``receive`` reports no frame.

        Raises:
            FileNotFoundError: If no block has that name.
            ValueError: If the block is not an EtherCAT wire of this layout version.
        """
        shm = _attach_untracked(name)
        magic, version, n, size = _HEADER.unpack_from(shm.buf, 0)
        expected = _Layout(n).size if magic == MAGIC and version == LAYOUT_VERSION and 1 <= n <= MAX_SLAVES else None
        if expected is None or size != expected or shm.size < expected:
            shm.close()
            raise ValueError(
                f"shared memory {name!r}: magic {magic!r} version {version}, {n} slave(s), {shm.size} bytes: "
                f"expected {MAGIC!r} version {LAYOUT_VERSION}, 1..{MAX_SLAVES} slaves and the block size for them"
            )
        self._shm: SharedMemory | None = shm
        self._buf = shm.buf
        self._layout = layout = _Layout(n)
        self._identities: list[tuple[str, int, int]] = []
        for k in range(n):
            vendor, product, raw_name = _ID.unpack_from(self._buf, layout.slot(k))
            self._identities.append((raw_name.rstrip(b"\0").decode("ascii"), vendor, product))
        self._rx_sizes = [_SIZES.unpack_from(self._buf, layout.slot(k) + _SIZES_OFF)[0] for k in range(n)]
        self._stale_timeout_s = stale_timeout_s
        self._out_seq = _U32.unpack_from(self._buf, _OUT)[0] & ~1
        self._al_seq = [_U32.unpack_from(self._buf, layout.slot(k) + _AL_REQ)[0] for k in range(n)]
        self._mbx_seq = [_U32.unpack_from(self._buf, layout.slot(k) + _MBX_REQ_SEQ)[0] for k in range(n)]
        self._found = tuple(range(n))  # position -> slot, set by slave_count
        self._last_cycle = -1
        self._last_progress_s = time.perf_counter()
        self._inputs: tuple[bytes, ...] = (b"",) * n
        #: reads that found the host mid-write SEQLOCK_RETRIES times and kept the last inputs
        self.torn_reads = 0
        self._last_body: tuple[Any, ...] = (0,) + (0, 0, 0, 0, 0, 0, b"") * n

    @property
    def slaves(self) -> int:
        """Slaves on the line the block carries (answering or not)."""
        return self._layout.n

    def _status(self) -> tuple[Any, ...]:
        buf, inp, body = self._buf, self._layout.inp, self._layout.in_body
        for _ in range(SEQLOCK_RETRIES):
            seq = _U32.unpack_from(buf, inp)[0]
            if seq & 1:
                continue
            values = body.unpack_from(buf, inp + 4)
            if _U32.unpack_from(buf, inp)[0] == seq:
                self._last_body = values
                return values
        self.torn_reads += 1
        return self._last_body

    @staticmethod
    def _slot_status(status: tuple[Any, ...], slot: int) -> tuple[Any, ...]:
        """(AL status, code, ack seq, connected, wkc, inputs) of one slot."""
        *head, length, image = status[1 + 7 * slot : 8 + 7 * slot]
        return (*head, image[:length])

    @property
    def name(self) -> str:
        """The block's name."""
        return self._shm.name if self._shm is not None else "<closed>"

    def send(self, outputs: Sequence[bytes]) -> None:
        """Publish one frame's outputs, one image per position (b"" = none mapped).

        Raises:
            ValueError: An image that is neither empty nor its twin's outputs size.
        """
        values: list[Any] = [0, b""] * self._layout.n
        for pos, image in enumerate(outputs):
            slot = self._found[pos]
            if len(image) not in (0, self._rx_sizes[slot]):
                raise ValueError(f"outputs of slave {pos + 1}: {len(image)} bytes, expected 0 or {self._rx_sizes[slot]}")
            values[2 * slot], values[2 * slot + 1] = len(image), image
        buf = self._buf
        seq = self._out_seq
        _store_u32(buf, _OUT, (seq + 1) & _U32_MASK)
        self._layout.out_body.pack_into(buf, _OUT + 4, *values)
        self._out_seq = (seq + 2) & _U32_MASK
        _store_u32(buf, _OUT, self._out_seq)

    def receive(self) -> tuple[int, tuple[bytes, ...]]:
        """(working counter, inputs per position) last published; (-1, last inputs) if the host stopped serving."""
        status = self._status()
        now = time.perf_counter()
        if status[0] != self._last_cycle:
            self._last_cycle, self._last_progress_s = status[0], now
        elif now - self._last_progress_s > self._stale_timeout_s:
            return ecat.NO_FRAME, self._inputs
        wkc, inputs = 0, []
        for slot in self._found:
            _, _, _, _, contribution, image = self._slot_status(status, slot)
            wkc += contribution
            inputs.append(image)
        self._inputs = tuple(inputs)
        return wkc, self._inputs

    def slave_count(self, timeout_s: float) -> int:
        """The connected slaves, numbered in line order, once the host serves; -1 if it does not within ``timeout_s``."""
        first = self._status()[0]
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            status = self._status()
            if status[0] != first:
                self._found = tuple(k for k in range(self._layout.n) if self._slot_status(status, k)[3])
                self._inputs = (b"",) * len(self._found)
                return len(self._found)
            time.sleep(POLL_INTERVAL_S)
        return ecat.NO_FRAME

    def identity(self, pos: int) -> tuple[str, int, int]:
        """(name, vendor id, product code) of the slave at ``pos``, from its slot."""
        return self._identities[self._found[pos]]

    def request_state(self, pos: int, state: int) -> None:
        """Post an AL control request for the slave at ``pos``; the host applies it at its next service."""
        slot = self._found[pos]
        self._al_seq[slot] = seq = (self._al_seq[slot] + 1) & _U32_MASK
        offset = self._layout.slot(slot) + _AL_REQ
        # payload first, sequence last, each a single store: the host acts on a new sequence, so
        # it must never see the new one before the state it announces
        _store_u32(self._buf, offset + 4, state)
        _store_u32(self._buf, offset, seq)

    def read_al(self, pos: int) -> tuple[int, int]:
        """(AL status, AL status code) of the slave at ``pos`` as last published."""
        al_state, al_status, _, connected, _, _ = self._slot_status(self._status(), self._found[pos])
        return (al_state, al_status) if connected else (ecat.NONE_STATE, 0)

    def wait_al_state(self, pos: int, expected: int, timeout_s: float) -> int:
        """Poll until the slave's last AL request was applied and its state is ``expected``; return the state found."""
        slot = self._found[pos]
        deadline = time.perf_counter() + timeout_s
        while True:
            al_state, _, ack_seq, connected, _, _ = self._slot_status(self._status(), slot)
            done = ack_seq == self._al_seq[slot] and connected and al_state & ecat.STATE_MASK == expected
            if done or time.perf_counter() >= deadline:
                return al_state if connected else ecat.NONE_STATE
            time.sleep(POLL_INTERVAL_S)

    def sdo_read(self, pos: int, index: int, subindex: int, timeout_s: float) -> tuple[int, bytes]:
        """SDO upload through the slave's mailbox; raises TimeoutError without an answer."""
        return self._mailbox(pos, OP_SDO_UPLOAD, index, subindex, b"", timeout_s)

    def sdo_write(self, pos: int, index: int, subindex: int, data: bytes, timeout_s: float) -> int:
        """SDO download through the slave's mailbox; raises TimeoutError without an answer."""
        return self._mailbox(pos, OP_SDO_DOWNLOAD, index, subindex, data, timeout_s)[0]

    def register_write(self, pos: int, address: int, data: bytes, timeout_s: float) -> int:
        """An ESC register write, carried in the mailbox slot; raises TimeoutError without an answer."""
        return self._mailbox(pos, OP_REGISTER_WRITE, address, 0, data, timeout_s)[0]

    def _mailbox(self, pos: int, op: int, index: int, subindex: int, data: bytes, timeout_s: float) -> tuple[int, bytes]:
        if len(data) > MAILBOX_DATA_MAX:
            raise ValueError(f"SDO data of {len(data)} bytes, at most {MAILBOX_DATA_MAX} fit the mailbox")
        slot = self._found[pos]
        buf, base = self._buf, self._layout.slot(slot)
        _MBX_REQ.pack_into(buf, base + _MBX_REQ_OFF, op, subindex, index, len(data))
        buf[base + _MBX_DATA_REQ : base + _MBX_DATA_REQ + len(data)] = data
        self._mbx_seq[slot] = seq = (self._mbx_seq[slot] + 1) & _U32_MASK
        _store_u32(buf, base + _MBX_REQ_SEQ, seq)
        deadline = time.perf_counter() + timeout_s
        while _U32.unpack_from(buf, base + _MBX_RESP_SEQ)[0] != seq:
            if time.perf_counter() >= deadline:
                raise TimeoutError(f"no SDO reply for 0x{index:04X}:{subindex:02X} from slave {pos + 1} within {timeout_s} s")
            time.sleep(POLL_INTERVAL_S)
        abort, length = _MBX_RESP.unpack_from(buf, base + _MBX_RESP_OFF)
        return abort, bytes(buf[base + _MBX_DATA_RESP : base + _MBX_DATA_RESP + length])

    def close(self) -> None:
        """Detach (never unlinks: the host owns the block). Idempotent."""
        if self._shm is not None:
            shm, self._shm = self._shm, None
            del self._buf
            shm.close()
