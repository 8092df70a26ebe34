"""Shared-memory wire between ``SimMaster`` (control process) and a ``CspSlaveTwin`` (simulation).

The simulation process owns the block (``ShmWireHost``) and calls ``service()`` once per cycle,
before ``twin.cycle()``; the control process attaches (``ShmWireClient``) and hands the client
to ``SimMaster``. Per-tick calls never block: ``send`` and ``receive`` each copy one small
region under a sequence lock (the writer makes the sequence odd, writes, makes it even; the
reader retries if the sequence was odd or changed). Set-up calls (AL state, SDO) post a request
with a new sequence number and poll for the answer with a named timeout.

Block layout (little-endian, ``BLOCK_SIZE`` bytes)::

    off  type      field                               writer
    0    4s        magic b"HECW"                       host, once
    4    u32       layout version (1)                  host, once
    8    u32       vendor id                           host, once
    12   u32       product code                        host, once
    16   32s       slave name, NUL padded              host, once
    64   u32       out_seq (odd while writing)         client  \\ outputs (RxPDO)
    68   6s        outputs image                       client  /
    80   u32       al_req_seq                          client  \\ AL control request
    84   u32       al_req_state (incl. ACK 0x10)       client  /
    96   u32       in_seq (odd while writing)          host    \\ inputs and status
    100  u32       host_cycle (services so far)        host     |
    104  i32       working counter                     host     |
    108  u16       AL status (state | error 0x10)      host     |
    110  u16       AL status code                      host     |
    112  u32       al_ack_seq (last AL request done)   host     |
    116  u8        connected                           host     |
    117  6s        inputs image                        host    /
    128  u32       mbx_req_seq                         client  \\ mailbox request
    132  u8        op (1 SDO upload, 2 SDO download)   client   |
    133  u8        subindex                            client   |
    134  u16       index                               client   |
    136  u32       data length                         client   |
    140  256s      data                                client  /
    400  u32       mbx_resp_seq (= request answered)   host    \\ mailbox response
    404  u32       abort code (0 = ok)                 host     |
    408  u32       data length                         host     |
    412  256s      data                                host    /

The lock relies on stores becoming visible in program order (x86-64 TSO); the sequence fields
are 4-byte aligned. Only the host unlinks the block: the client attaches without registering it
with multiprocessing's resource tracker, which would otherwise unlink it when the control
process exits (CPython gh-82300, fixed by ``track=False`` in 3.13).
"""
from __future__ import annotations

import os
import secrets
import struct
import sys
import threading
import time
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory
from typing import Any, Callable

from drivers.ethercat import protocol as ecat
from sim_devices.ethercat_twin import CspSlaveTwin

BLOCK_SIZE = 1024
MAGIC = b"HECW"
LAYOUT_VERSION = 1
MAILBOX_DATA_MAX = 256
#: the writer's critical section is a few hundred ns, but the writer can be preempted inside it
#: for milliseconds; the reader then keeps the last consistent inputs (as a lost frame would)
#: rather than spin, since it runs in the control loop
SEQLOCK_RETRIES = 50
POLL_INTERVAL_S = 0.0002  # set-up calls only
DEFAULT_STALE_TIMEOUT_S = 0.25  # no host service for this long = no frame comes back
OP_SDO_UPLOAD = 1
OP_SDO_DOWNLOAD = 2

_HEADER = struct.Struct("<4sIII32s")
_OUT_SEQ, _OUT_IMAGE = 64, 68
_AL_REQ = struct.Struct("<II")
_AL_REQ_OFF = 80
_IN_SEQ = 96
_IN_BODY = struct.Struct("<IiHHIB6s")
_IN_BODY_OFF = 100
_MBX_REQ_SEQ = 128
_MBX_REQ = struct.Struct("<BBHI")
_MBX_REQ_OFF = 132
_MBX_DATA_REQ = 140
_MBX_RESP_SEQ = 400
_MBX_RESP = struct.Struct("<II")
_MBX_RESP_OFF = 404
_MBX_DATA_RESP = 412
_U32 = struct.Struct("<I")
_U32_MASK = 0xFFFFFFFF
_REGISTER_LOCK = threading.Lock()


class ShmWireHost:
    """The simulation side: owns the block and serves the twin from it."""

    def __init__(self, twin: CspSlaveTwin, name: str | None = None) -> None:
        """Create the block.

        Args:
            twin: The slave to serve.
            name: Shared-memory name; None lets the OS choose (read it from ``.name``).

        Raises:
            FileExistsError: If a block with that name exists.
        """
        self._twin = twin
        if name is None:
            # named like the runtime's rings (HIL_SHM_PREFIX, default "hil"): whose block it is shows
            name = f"{os.environ.get('HIL_SHM_PREFIX', 'hil')}-wire-{secrets.token_hex(6)}"
        self._shm: SharedMemory | None = SharedMemory(name=name, create=True, size=BLOCK_SIZE)
        self.name = self._shm.name
        buf = self._shm.buf
        buf[:BLOCK_SIZE] = bytes(BLOCK_SIZE)
        twin_name, vendor, product = twin.identity
        _HEADER.pack_into(buf, 0, MAGIC, LAYOUT_VERSION, vendor, product, twin_name.encode("ascii"))
        self._cycle = 0
        self._in_seq = 0
        self._out_seq_seen = 0
        self._al_seq_seen = 0
        self._mbx_seq_seen = 0
        self._publish()

    def service(self) -> None:
        """Take the newest outputs, apply the pending AL and mailbox requests, publish inputs."""
        if self._shm is None:
            raise ValueError("ShmWireHost.service() after close()")
        buf = self._shm.buf
        # outputs first: the client sends them before it requests OP, as frames arrive on a line
        seq = _U32.unpack_from(buf, _OUT_SEQ)[0]
        torn = bool(seq & 1)
        if seq != self._out_seq_seen and not torn:
            outputs = bytes(buf[_OUT_IMAGE : _OUT_IMAGE + ecat.RXPDO_SIZE])
            torn = _U32.unpack_from(buf, _OUT_SEQ)[0] != seq
            if not torn:
                self._twin.pd_write(outputs)
                self._out_seq_seen = seq
        al_seq, al_state = _AL_REQ.unpack_from(buf, _AL_REQ_OFF)
        if al_seq != self._al_seq_seen and not torn:  # torn: a request may follow those outputs
            self._twin.al_request(al_state)
            self._al_seq_seen = al_seq
        mbx_seq = _U32.unpack_from(buf, _MBX_REQ_SEQ)[0]
        if mbx_seq != self._mbx_seq_seen:
            if self._serve_mailbox(buf):
                _store_u32(buf, _MBX_RESP_SEQ, mbx_seq)
            self._mbx_seq_seen = mbx_seq
        self._cycle = (self._cycle + 1) & _U32_MASK
        self._publish()

    def _serve_mailbox(self, buf: memoryview) -> bool:
        op, subindex, index, length = _MBX_REQ.unpack_from(buf, _MBX_REQ_OFF)
        data = b""
        if not self._twin.connected:
            return False  # no reply: the client times out
        if op == OP_SDO_UPLOAD:
            abort, data = self._twin.sdo_read(index, subindex)
        elif op == OP_SDO_DOWNLOAD:
            abort = self._twin.sdo_write(index, subindex, bytes(buf[_MBX_DATA_REQ : _MBX_DATA_REQ + length]))
        else:
            abort = ecat.SDO_ABORT_UNKNOWN_COMMAND
        data = data[:MAILBOX_DATA_MAX]
        _MBX_RESP.pack_into(buf, _MBX_RESP_OFF, abort, len(data))
        buf[_MBX_DATA_RESP : _MBX_DATA_RESP + len(data)] = data
        return True

    def _publish(self) -> None:
        assert self._shm is not None
        buf = self._shm.buf
        wkc, inputs = self._twin.pd_read()
        al_state, al_status = self._twin.al_status
        self._in_seq = (self._in_seq + 1) & _U32_MASK
        _store_u32(buf, _IN_SEQ, self._in_seq)  # odd: writing
        _IN_BODY.pack_into(
            buf, _IN_BODY_OFF, self._cycle, wkc, al_state, al_status, self._al_seq_seen, self._twin.connected, inputs
        )
        self._in_seq = (self._in_seq + 1) & _U32_MASK
        _store_u32(buf, _IN_SEQ, self._in_seq)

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
        magic, version, vendor, product, raw_name = _HEADER.unpack_from(shm.buf, 0)
        if magic != MAGIC or version != LAYOUT_VERSION or shm.size < BLOCK_SIZE:
            shm.close()
            raise ValueError(
                f"shared memory {name!r}: magic {magic!r} version {version}, size {shm.size}: expected "
                f"{MAGIC!r} version {LAYOUT_VERSION}, >= {BLOCK_SIZE} bytes"
            )
        self._shm: SharedMemory | None = shm
        self._buf = shm.buf
        self._identity = (raw_name.rstrip(b"\0").decode("ascii"), vendor, product)
        self._stale_timeout_s = stale_timeout_s
        self._out_seq = _U32.unpack_from(self._buf, _OUT_SEQ)[0] & ~1
        self._al_seq = _AL_REQ.unpack_from(self._buf, _AL_REQ_OFF)[0]
        self._mbx_seq = _U32.unpack_from(self._buf, _MBX_REQ_SEQ)[0]
        self._last_cycle = -1
        self._last_progress_s = time.perf_counter()
        self._inputs = bytes(ecat.TXPDO_SIZE)
        #: reads that found the host mid-write SEQLOCK_RETRIES times and kept the last inputs
        self.torn_reads = 0
        self._last_body: tuple[int, int, int, int, int, int, bytes] = (0, ecat.NO_FRAME, 0, 0, 0, 0, self._inputs)

    def _status(self) -> tuple[int, int, int, int, int, int, bytes]:
        buf = self._buf
        for _ in range(SEQLOCK_RETRIES):
            seq = _U32.unpack_from(buf, _IN_SEQ)[0]
            if seq & 1:
                continue
            body = _IN_BODY.unpack_from(buf, _IN_BODY_OFF)
            if _U32.unpack_from(buf, _IN_SEQ)[0] == seq:
                self._last_body = body
                return body
        self.torn_reads += 1
        return self._last_body

    @property
    def name(self) -> str:
        """The block's name."""
        return self._shm.name if self._shm is not None else "<closed>"

    def send(self, outputs: bytes) -> None:
        """Publish the outputs image (one frame)."""
        buf = self._buf
        seq = self._out_seq
        _store_u32(buf, _OUT_SEQ, (seq + 1) & _U32_MASK)
        buf[_OUT_IMAGE : _OUT_IMAGE + ecat.RXPDO_SIZE] = outputs
        self._out_seq = (seq + 2) & _U32_MASK
        _store_u32(buf, _OUT_SEQ, self._out_seq)

    def receive(self) -> tuple[int, bytes]:
        """(working counter, inputs) last published; (-1, last inputs) if the host stopped serving."""
        cycle, wkc, _, _, _, _, inputs = self._status()
        now = time.perf_counter()
        if cycle != self._last_cycle:
            self._last_cycle, self._last_progress_s = cycle, now
        elif now - self._last_progress_s > self._stale_timeout_s:
            return ecat.NO_FRAME, self._inputs
        self._inputs = inputs
        return wkc, inputs

    def slave_count(self, timeout_s: float) -> int:
        """1 (or 0 if the slave is disconnected) once the host serves; -1 if it does not within ``timeout_s``."""
        first = self._status()[0]
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            status = self._status()
            if status[0] != first:
                return 1 if status[5] else 0
            time.sleep(POLL_INTERVAL_S)
        return ecat.NO_FRAME

    def identity(self) -> tuple[str, int, int]:
        """(name, vendor id, product code) from the block header."""
        return self._identity

    def request_state(self, state: int) -> None:
        """Post an AL control request; the host applies it at its next service."""
        self._al_seq = (self._al_seq + 1) & _U32_MASK
        # payload first, sequence last, each a single store: the host acts on a new sequence, so
        # it must never see the new one before the state it announces
        _store_u32(self._buf, _AL_REQ_OFF + 4, state)
        _store_u32(self._buf, _AL_REQ_OFF, self._al_seq)

    def read_al(self) -> tuple[int, int]:
        """(AL status, AL status code) last published."""
        _, _, al_state, al_status, _, connected, _ = self._status()
        return (al_state, al_status) if connected else (ecat.NONE_STATE, 0)

    def wait_al_state(self, expected: int, timeout_s: float) -> int:
        """Poll until the last AL request was applied and the state is ``expected``; return the state found."""
        deadline = time.perf_counter() + timeout_s
        while True:
            _, _, al_state, _, ack_seq, connected, _ = self._status()
            done = ack_seq == self._al_seq and connected and al_state & ecat.STATE_MASK == expected
            if done or time.perf_counter() >= deadline:
                return al_state if connected else ecat.NONE_STATE
            time.sleep(POLL_INTERVAL_S)

    def sdo_read(self, index: int, subindex: int, timeout_s: float) -> tuple[int, bytes]:
        """SDO upload through the mailbox; raises TimeoutError without an answer."""
        return self._mailbox(OP_SDO_UPLOAD, index, subindex, b"", timeout_s)

    def sdo_write(self, index: int, subindex: int, data: bytes, timeout_s: float) -> int:
        """SDO download through the mailbox; raises TimeoutError without an answer."""
        return self._mailbox(OP_SDO_DOWNLOAD, index, subindex, data, timeout_s)[0]

    def _mailbox(self, op: int, index: int, subindex: int, data: bytes, timeout_s: float) -> tuple[int, bytes]:
        if len(data) > MAILBOX_DATA_MAX:
            raise ValueError(f"SDO data of {len(data)} bytes, at most {MAILBOX_DATA_MAX} fit the mailbox")
        buf = self._buf
        _MBX_REQ.pack_into(buf, _MBX_REQ_OFF, op, subindex, index, len(data))
        buf[_MBX_DATA_REQ : _MBX_DATA_REQ + len(data)] = data
        self._mbx_seq = (self._mbx_seq + 1) & _U32_MASK
        _store_u32(buf, _MBX_REQ_SEQ, self._mbx_seq)
        deadline = time.perf_counter() + timeout_s
        while _U32.unpack_from(buf, _MBX_RESP_SEQ)[0] != self._mbx_seq:
            if time.perf_counter() >= deadline:
                raise TimeoutError(f"no SDO reply for 0x{index:04X}:{subindex:02X} within {timeout_s} s")
            time.sleep(POLL_INTERVAL_S)
        abort, length = _MBX_RESP.unpack_from(buf, _MBX_RESP_OFF)
        return abort, bytes(buf[_MBX_DATA_RESP : _MBX_DATA_RESP + length])

    def close(self) -> None:
        """Detach (never unlinks: the host owns the block). Idempotent."""
        if self._shm is not None:
            shm, self._shm = self._shm, None
            del self._buf
            shm.close()
