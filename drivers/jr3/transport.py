"""Word-map transports for the JR3 driver: a memory-mapped file of 32-bit slots, or jr3pci ioctls.

A transport gives the driver the DSP's sensor map by word offset (``read_words``,
``write_word``), whatever carries it:

* ``MmapWordMap``: any file whose bytes are the map's PCI slots (4 bytes per word, little-endian,
  the word in the low half). ``Jr3ShmTransport`` maps the twin's shared-memory file (the map at
  byte 0); ``PciBarMap`` maps a card's BAR0 through sysfs (``resource0``), the map at
  ``channel * 0x80000 + 0x10000``. Both are plain ``mmap`` of a file.
* ``Jr3IoctlTransport``: the jr3pci-linux character device (``/dev/jr3``), which reaches only
  the filter blocks' first six words, the full scales and the reset-offsets command; it says
  so (``word_access = False``) and refuses any other word with a TransportError.
"""
from __future__ import annotations

import mmap
import os
import re
import struct
from typing import Protocol

from drivers.errors import TransportError
from drivers.jr3 import protocol as p

SYSFS_PCI_DEVICES = "/sys/bus/pci/devices"


class WordMap(Protocol):
    """What the driver needs of a transport: the sensor map by word offset."""

    word_access: bool
    """True when every word of the map can be read (False: the ioctl API's few words only)."""

    def read_words(self, offset: int, n: int) -> tuple[int, ...]:
        """``n`` consecutive words from ``offset`` as u16."""
        ...

    def write_word(self, offset: int, value: int) -> None:
        """Store one word (s16 or u16 value)."""
        ...

    def close(self) -> None:
        """Release the transport (idempotent)."""
        ...


class MmapWordMap:
    """The sensor map in a memory-mapped file of 32-bit little-endian slots, the word in the low half.

    The upper half of a slot is don't-care (comedi's ``get_s16`` truncates ``readl``): reads
    drop it, writes store zero there.
    """

    word_access = True

    def __init__(self, path: str, *, base_byte: int = 0, device: str = "jr3", what: str = "JR3 word map") -> None:
        """Map ``SENSOR_WORDS`` slots of ``path`` from ``base_byte``.

        Args:
            path: an existing file (a /dev/shm file, a sysfs ``resource0``).
            base_byte: where the map starts in the file; must be a multiple of the page size
                (mmap maps whole pages) or is mapped from the page below it.
            device: the device's name in errors.
            what: what the file is, for errors.

        Raises:
            TransportError: the file is missing, too short or cannot be mapped.
        """
        self._device = device
        self._what = what
        self._path = path
        length = p.SENSOR_WORDS * p.BYTES_PER_WORD
        page = base_byte - base_byte % mmap.ALLOCATIONGRANULARITY
        self._skip = base_byte - page
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError as err:
            raise TransportError(f"cannot open {what} {path!r}: {err}", device=device) from err
        try:
            size = os.fstat(fd).st_size
            # sysfs resource files report their BAR size; a file shorter than the map is not one
            if size and size < base_byte + length:
                raise TransportError(f"{what} {path!r} has {size} bytes: expected at least "
                                     f"{base_byte + length} (map at byte 0x{base_byte:X})", device=device)
            self._mm: mmap.mmap | None = mmap.mmap(fd, self._skip + length, mmap.MAP_SHARED,
                                                   mmap.PROT_READ | mmap.PROT_WRITE, offset=page)
        except TransportError:
            os.close(fd)
            raise
        except (OSError, ValueError) as err:
            os.close(fd)
            raise TransportError(f"cannot map {what} {path!r} at byte 0x{base_byte:X}: {err}", device=device) from err
        os.close(fd)  # the mapping keeps the file; no descriptor needs to stay open

    @property
    def path(self) -> str:
        """The mapped file."""
        return self._path

    def read_words(self, offset: int, n: int) -> tuple[int, ...]:
        """``n`` words from word ``offset``, each the low 16 bits of its slot.

        Raises:
            TransportError: closed, or the range is outside the map.
        """
        mm = self._check(offset, n)
        return tuple(v & 0xFFFF for v in struct.unpack_from(f"<{n}I", mm, self._skip + 4 * offset))

    def write_word(self, offset: int, value: int) -> None:
        """Store ``value`` (s16 or u16) in word ``offset``'s slot, upper half zero.

        Raises:
            TransportError: closed, or the offset is outside the map.
            ValueError: the value does not fit 16 bits.
        """
        mm = self._check(offset, 1)
        struct.pack_into("<I", mm, self._skip + 4 * offset, p.to_u16(value))

    def close(self) -> None:
        """Unmap; calling it again does nothing."""
        mm, self._mm = self._mm, None
        if mm is not None:
            mm.close()

    def _check(self, offset: int, n: int) -> mmap.mmap:
        if self._mm is None:
            raise TransportError(f"{self._what} {self._path!r} is closed", device=self._device)
        if offset < 0 or n < 0 or offset + n > p.SENSOR_WORDS:
            raise TransportError(f"JR3 words 0x{offset:X}+{n} are outside the sensor map "
                                 f"(0x000-0x{p.SENSOR_WORDS - 1:X})", device=self._device)
        return self._mm


class Jr3ShmTransport(MmapWordMap):
    """An existing shared-memory file holding the sensor map at byte 0 (the twin's, by path)."""

    def __init__(self, path: str, *, device: str = "jr3") -> None:
        """Raises: TransportError: the file is missing or shorter than the map."""
        super().__init__(path, base_byte=0, device=device, what="JR3 shared-memory map")


_PCI_ADDR = re.compile(r"^(?:([0-9a-fA-F]{4}):)?([0-9a-fA-F]{2}):([0-9a-fA-F]{2})\.([0-7])$")


def normalise_pci_address(addr: str) -> str:
    """``03:00.0`` or ``0000:03:00.0`` -> ``0000:03:00.0``.

    Raises:
        ValueError: not a PCI address.
    """
    m = _PCI_ADDR.match(addr)
    if not m:
        raise ValueError(f"PCI address {addr!r}: expected DDDD:BB:SS.F such as 0000:03:00.0")
    dom, bus, slot, fn = m.groups()
    return f"{(dom or '0000').lower()}:{bus.lower()}:{slot.lower()}.{fn}"


class PciBarMap(MmapWordMap):
    """One channel's sensor map in a JR3 PCI card's BAR0, mapped through sysfs.

    Needs read-write access to ``/sys/bus/pci/devices/<addr>/resource0`` (root, or a udev rule
    giving the group access) and the card's DSP running its firmware (comedi's ``jr3_pci``
    loads it; unbind comedi afterwards or map alongside it, both only read and write words).
    """

    def __init__(self, address: str, *, channel: int = 0, data_base_byte: int = p.DATA_BASE_BYTE,
                 sysfs_root: str = SYSFS_PCI_DEVICES, device: str = "jr3") -> None:
        """Check the card's identity in sysfs and map the channel's sensor map.

        Args:
            address: PCI address, e.g. ``0000:03:00.0``.
            channel: sensor channel on the card, 0..3 (the card's device id bounds it).
            data_base_byte: the map's byte offset inside the channel block: 0x10000 (comedi,
                Orocos) or 0x18000 (jr3pci-linux); see ``protocol``.
            sysfs_root: where PCI devices are listed (tests point it at a directory of files).
            device: the device's name in errors.

        Raises:
            ValueError: a malformed address or channel.
            TransportError: no such device, not a JR3 card, a channel the card lacks, or the BAR
                cannot be mapped.
        """
        addr = normalise_pci_address(address)
        if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel <= 3:
            raise ValueError(f"JR3 channel {channel!r}: expected an integer in [0, 3]")
        if data_base_byte not in (p.DATA_BASE_BYTE, p.DATA_BASE_BYTE_JR3PCI):
            raise ValueError(f"JR3 data base 0x{data_base_byte:X}: expected 0x10000 (comedi) or 0x18000 (jr3pci-linux)")
        dev_dir = os.path.join(sysfs_root, addr)
        vendor, dev_id = self._id(dev_dir, "vendor", device), self._id(dev_dir, "device", device)
        if vendor != p.PCI_VENDOR_ID or dev_id not in p.PCI_DEVICE_CHANNELS:
            known = ", ".join(f"0x{d:04x}" for d in p.PCI_DEVICE_CHANNELS)
            raise TransportError(f"PCI device {addr} is {vendor:04x}:{dev_id:04x}: expected a JR3 receiver "
                                 f"(vendor 0x{p.PCI_VENDOR_ID:04x}, device {known})", device=device)
        channels = p.PCI_DEVICE_CHANNELS[dev_id]
        if channel >= channels:
            raise TransportError(f"PCI device {addr} (0x{dev_id:04x}) has {channels} channel(s): channel {channel} "
                                 f"does not exist (expected 0..{channels - 1})", device=device)
        self.address, self.channel = addr, channel
        super().__init__(os.path.join(dev_dir, "resource0"),
                         base_byte=channel * p.CHANNEL_STRIDE_BYTES + data_base_byte,
                         device=device, what=f"JR3 PCI BAR0 of {addr}")

    @staticmethod
    def _id(dev_dir: str, name: str, device: str) -> int:
        path = os.path.join(dev_dir, name)
        try:
            with open(path) as fh:
                return int(fh.read().strip(), 16)
        except (OSError, ValueError) as err:
            raise TransportError(f"cannot read {path}: {err} (is the PCI address right? `lspci -d 1762:` lists "
                                 f"JR3 cards)", device=device) from err


class Jr3IoctlTransport:
    """The jr3pci-linux character device: filter blocks, full scales and reset offsets only.

    The ioctl API (``jr3pci-ioctl.h``, the 11-per-sensor numbering of the module's HEAD; an
    older module numbers 10 per sensor, and header and module must match) reads a filter's six
    values and the eight full scales, and writes 0x0800 to command_word0; nothing else. So this
    transport serves those words and refuses every other one, and the driver, seeing
    ``word_access = False``, skips what it cannot see (identity, counters, error bits).

    Decision: ZEROOFFS returns without waiting for the DSP, and the API has no way to read
    command_word0, so a read of command_word0 answers 0 (done); the DSP applies offsets
    within 2 ms (jr3_pci.h).
    """

    word_access = False

    def __init__(self, path: str = "/dev/jr3", *, card: int = 0, device: str = "jr3") -> None:
        """Open the device node.

        Raises:
            ValueError: card outside 0..3.
            TransportError: the node cannot be opened (module not loaded, no ``mknod``).
        """
        self._req_filters = [p.ioctl_filter(card, n) for n in range(p.N_FILTERS)]
        self._req_fs = p.ioctl_get_full_scales(card)
        self._req_zero = p.ioctl_zero_offsets(card)
        self._device, self._path, self.card = device, path, card
        try:
            self._fd = os.open(path, os.O_RDWR)
        except OSError as err:
            raise TransportError(f"cannot open {path!r}: {err} (jr3pci-linux: load the module, "
                                 f"`mknod {path} c 39 0`)", device=device) from err

    def read_words(self, offset: int, n: int) -> tuple[int, ...]:
        """Words inside a filter block's fx..mz, the full scales, or command_word0.

        Raises:
            TransportError: a word the ioctl API does not reach, or the ioctl failed.
        """
        for i in range(p.N_FILTERS):
            start = p.filter_block(i)
            if start <= offset and offset + n <= start + 6:
                vals = self._ioctl(self._req_filters[i], p.SIX_AXIS_ARRAY_BYTES, f"FILTER{i}")
                return tuple(v & 0xFFFF for v in vals[offset - start:offset - start + n])
        if p.FULL_SCALE <= offset and offset + n <= p.FULL_SCALE + 8:
            vals = self._ioctl(self._req_fs, p.FORCE_ARRAY_BYTES, "GET_FULL_SCALES")
            return tuple(v & 0xFFFF for v in vals[offset - p.FULL_SCALE:offset - p.FULL_SCALE + n])
        if offset == p.COMMAND_WORD0 and n == 1:
            return (0,)
        raise TransportError(f"JR3 words 0x{offset:X}+{n}: the jr3pci ioctl API reaches only filter0..6 fx..mz, "
                             f"full_scale and command_word0; use jr3://pci/<address> for the whole map",
                             device=self._device)

    def write_word(self, offset: int, value: int) -> None:
        """Only 0x0800 (reset offsets) into command_word0, through ZEROOFFS.

        Raises:
            TransportError: any other write, or the ioctl failed.
        """
        if offset == p.COMMAND_WORD0 and p.to_u16(value) == p.CMD_RESET_OFFSETS:
            self._ioctl(self._req_zero, 0, "ZEROOFFS")
            return
        raise TransportError(f"JR3 write of 0x{p.to_u16(value):04X} to word 0x{offset:X}: the jr3pci ioctl API only "
                             f"writes reset_offsets (0x0800) to command_word0", device=self._device)

    def close(self) -> None:
        """Close the node; calling it again does nothing."""
        fd, self._fd = self._fd, -1
        if fd >= 0:
            os.close(fd)

    def _ioctl(self, request: int, size: int, name: str) -> tuple[int, ...]:
        import fcntl  # POSIX only; imported here so the module imports everywhere

        if self._fd < 0:
            raise TransportError(f"{self._path!r} is closed", device=self._device)
        buf = bytearray(size)
        try:
            fcntl.ioctl(self._fd, request, buf, True) if size else fcntl.ioctl(self._fd, request)
        except OSError as err:
            raise TransportError(f"ioctl IOCTL{self.card}_JR3_{name} (0x{request:08X}) on {self._path!r} failed: "
                                 f"{err} (module and header numbering must match)", device=self._device) from err
        return struct.unpack(f"={size // 4}i", bytes(buf)) if size else ()
