"""Simulated FT232H USB-SPI bridge with an mmPSA-1808-class beamformer, as a pyusb backend.

Per the simulation principle (ARCHITECTURE.md), a dry run drives the array with the unchanged driver
stack: :class:`instruments.phased_array.PhasedArray` -> pyftdi ``SpiController`` -> pyusb ->
:class:`FtdiUsbBackend` (a ``usb.backend.IBackend``). Everything pyftdi sends is decoded the way
the chip would:

USB device (:class:`Ft232hSim`)
    Device / configuration / interface / endpoint descriptors of an FT232H (VID:PID 0403:6014,
    bcdDevice 0x0900, one vendor-class interface, bulk IN 0x81 and bulk OUT 0x02 of 512 bytes at
    high speed) and string descriptors (manufacturer, product, serial: the serial is what a
    ``ftdi://ftdi:232h:SERIAL/1`` URL selects).

FTDI vendor control requests (``bmRequestType`` 0x40 / 0xC0, as libftdi and pyftdi send them)
    0x00 reset / purge (wValue 0 = reset, 1 = purge host-to-chip, 2 = purge chip-to-host
    buffer), 0x01 modem control, 0x02 flow control, 0x03 baud rate (divisor decoded, see
    :attr:`Ft232hSim.baudrate`), 0x04 line properties, 0x05 poll modem status, 0x06 / 0x07
    event / error character, 0x09 / 0x0A set / get latency timer, 0x0B set bit mode (low byte =
    pin directions, high byte = mode; 0x02 = MPSSE), 0x0C read pins, 0x90 read EEPROM (blank).

Bulk IN framing
    Every bulk-in packet (512 bytes at high speed) starts with the two modem-status bytes
    (0x32: CTS and DSR set, low nibble reserved; 0x60: transmitter holding register and
    shifter empty), then up to 510 payload bytes; a read with nothing pending returns just the
    two status bytes, as the chip does when its latency timer expires. The chip's 1 KiB FIFOs
    are not modelled (replies never stall).

MPSSE engine (FTDI AN108, command processor for MPSSE)
    Set / get data bits low byte (ADBUS: SCK=0, DO=1, DI=2, CS=3, GPIOL0-3) and high byte
    (ACBUS); clock divisor ``f_TCK = 60 MHz / ((1 + divisor) * 2)``, or 12 MHz/(...) with
    divide-by-5 enabled (the power-on state); enable / disable divide-by-5, 3-phase clocking
    (``f_TCK`` x 2/3), adaptive clocking; loopback on / off; send immediate; wait-on-I/O (no
    wait: the pin is never driven); clock without data; drive-zero; and the data-shifting
    commands 0x10-0x3F: bytes or bits, out and/or in, either clock edge, MSB or LSB first.
    Clock-edge choices are recorded, not timed: any edge reaches the slave. An unknown opcode
    gets the chip's bad-command reply, 0xFA followed by the opcode.

SPI slave (:class:`BeamformerSim`, on the chip-select line ADBUS3)
    A chip-select-framed transaction of the mmsense register map
    (:data:`instruments.phased_array.REGISTER_MAP`, imported: the table is the single source of
    truth): two instruction bytes (R/W flag, 15-bit address) and then data bytes streaming
    through ascending addresses. MISO idles high (pulled up) whenever the chip is not driving
    it. Read-only writes and unmapped addresses set the sticky STATUS error flags. The
    simulated world reads the array's state from :attr:`BeamformerSim.beam_table`,
    :attr:`~BeamformerSim.active_beam`, :attr:`~BeamformerSim.mode`,
    :attr:`~BeamformerSim.temperature_c` and, for sample-accurate beams,
    :meth:`~BeamformerSim.beam_at` over the latch history that GPIO strobes
    (:meth:`~BeamformerSim.drive_gpio_word`) and SPI selections build.

Faults, on demand (:meth:`Ft232hSim.inject`): ``"no_device"`` (the bridge is unplugged: it
is no longer enumerated and every transfer fails with ENODEV), ``"corrupt_readback"`` (reads of
a register, by default the whole beam table, return the stored value XOR ``xor_mask``: a bad MISO
line), ``"stuck_bit"`` (one storage bit of a register is stuck at 0 or 1), ``"pll_unlock"``
(STATUS.PLL_LOCK reads 0) and ``"unpowered"`` (the beamformer ignores SPI; MISO reads 0xFF).
Faults last until :meth:`Ft232hSim.clear_faults`.

Two ways to plug it in: pass ``backend=FtdiUsbBackend(...)`` to ``PhasedArray`` (no global
state), or put the module's name in pyftdi's ``UsbTools.BACKENDS`` with
:func:`installed_in_pyftdi`, which is pyftdi's own backend hook and makes
``SpiController().configure(url)`` find the simulated bridges.
"""

from __future__ import annotations

import errno
import math
import struct
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
import usb.core
from usb.backend import IBackend

from instruments.phased_array import (
    ADDRESS_SPACE,
    BEAM_TABLE_BASE,
    BEAM_TABLE_BEAMS,
    BEAM_TABLE_ELEMENTS,
    BEAM_TABLE_STRIDE,
    OVERTEMPERATURE_THRESHOLD_C,
    PHASE_CODE_BITS,
    REGISTER_MAP,
    REGISTERS,
    SPI_READ_FLAG,
    BeamPinMap,
    Register,
    register_at,
    temperature_c_to_code,
)

__all__ = [
    "FAULTS",
    "FT232H_PRODUCT_ID",
    "FTDI_VENDOR_ID",
    "BeamLatch",
    "BeamformerSim",
    "Ft232hSim",
    "FtdiUsbBackend",
    "SpiTransaction",
    "get_backend",
    "installed_in_pyftdi",
]

FTDI_VENDOR_ID = 0x0403
FT232H_PRODUCT_ID = 0x6014
FT232H_BCD_DEVICE = 0x0900
HIGH_SPEED_PACKET_BYTES = 512
BULK_IN_ENDPOINT = 0x81
BULK_OUT_ENDPOINT = 0x02
LANGID_EN_US = 0x0409
#: Modem-status prefix of every bulk-in packet: CTS|DSR (low nibble reserved), THRE|TEMT.
MODEM_STATUS = bytes((0x32, 0x60))
BAD_COMMAND = 0xFA
#: MPSSE master clock: 60 MHz; divide-by-5 gives 12 MHz; TCK is half of either, over 1+divisor.
MPSSE_CLOCK_HZ = 60e6
MPSSE_DIV5_CLOCK_HZ = 12e6

FAULTS = ("no_device", "corrupt_readback", "stuck_bit", "pll_unlock", "unpowered")

# ADBUS pin roles in MPSSE SPI (pyftdi and FTDI AN114): SCK, DO (MOSI), DI (MISO), CS0.
SCK_PIN, DO_PIN, DI_PIN, CS0_PIN = 0, 1, 2, 3

# FTDI vendor requests
_REQ_RESET, _REQ_MODEM_CTRL, _REQ_FLOW_CTRL, _REQ_BAUDRATE, _REQ_DATA = 0x00, 0x01, 0x02, 0x03, 0x04
_REQ_POLL_MODEM, _REQ_EVENT_CHAR, _REQ_ERROR_CHAR = 0x05, 0x06, 0x07
_REQ_SET_LATENCY, _REQ_GET_LATENCY, _REQ_SET_BITMODE, _REQ_READ_PINS = 0x09, 0x0A, 0x0B, 0x0C
_REQ_READ_EEPROM = 0x90
_BITMODE_RESET, _BITMODE_MPSSE = 0x00, 0x02
# eighths of the baud-rate divisor's fractional part, indexed by the 3-bit code on the wire
_FRACTION_EIGHTHS = (0, 4, 2, 1, 3, 5, 6, 7)

# MPSSE opcodes with fixed lengths (opcode byte included); the data-shifting ones are decoded
_FIXED_LENGTH = {
    0x80: 3, 0x81: 1, 0x82: 3, 0x83: 1, 0x84: 1, 0x85: 1, 0x86: 3, 0x87: 1,
    0x88: 1, 0x89: 1, 0x8A: 1, 0x8B: 1, 0x8C: 1, 0x8D: 1, 0x8E: 2, 0x8F: 3,
    0x94: 1, 0x95: 1, 0x96: 1, 0x97: 1, 0x9C: 3, 0x9D: 3, 0x9E: 3,
}  # fmt: skip


def _no_device_error() -> usb.core.USBError:
    return usb.core.USBError("No such device (it may have been disconnected)", -4, errno.ENODEV)


def _stall_error() -> usb.core.USBError:
    return usb.core.USBError("Pipe error", -9, errno.EPIPE)


def _reverse_bits(byte: int) -> int:
    return int(f"{byte & 0xFF:08b}"[::-1], 2)


# =========================================================================== beamformer


@dataclass(frozen=True)
class SpiTransaction:
    """One CS-framed register transaction as the beamformer decoded it."""

    kind: str  # "read" or "write"
    address: int
    data: bytes


@dataclass(frozen=True)
class BeamLatch:
    """The array switched to ``beam`` (and TX or RX) at ``time_s``, latched by ``source``."""

    time_s: float
    beam: int
    tx: bool
    source: str  # "spi", "gpio" or "reset"


def _resolve_register(register: str | int | Register) -> Register:
    if isinstance(register, Register):
        return register
    if isinstance(register, str):
        try:
            return REGISTERS[register]
        except KeyError:
            raise ValueError(f"no register named {register!r} in the map") from None
    hit = register_at(int(register))
    if hit is None:
        raise ValueError(f"no register at address 0x{int(register):03X}")
    return hit[0]


class BeamformerSim:
    """The beamformer chip: the register file of :data:`REGISTER_MAP` behind an SPI slave port.

    ``chip_id`` / ``revision`` override the ID registers' reset values; ``temperature_c`` is the
    die temperature (the world may change it); ``clock`` timestamps SPI-latched beams (a USRP
    simulator passes its device clock so SPI and GPIO latches share a time base).
    """

    def __init__(
        self,
        *,
        chip_id: int | None = None,
        revision: int | None = None,
        temperature_c: float = 25.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        self._lock = threading.RLock()
        self._clock = clock
        self._regs = bytearray(ADDRESS_SPACE)
        self._reset_overrides: dict[str, int] = {}
        if chip_id is not None:
            self._reset_overrides["CHIP_ID"] = int(chip_id)
        if revision is not None:
            self._reset_overrides["CHIP_REVISION"] = int(revision)
        self.temperature_c = temperature_c
        self._corrupt: dict[int, int] = {}  # address -> xor mask on read
        self._stuck: dict[int, tuple[int, int]] = {}  # address -> (mask, forced bits)
        self._pll_unlocked = False
        self._unpowered = False
        self.transactions: deque[SpiTransaction] = deque(maxlen=4096)
        self._latch_level = False
        self._history_t: list[float] = []
        self._history_beam: list[int] = []
        self._history_tx: list[bool] = []
        self._history_source: list[str] = []
        self._power_on_reset()
        self._end_transaction()

    # -- register file ----------------------------------------------------------------------

    def _power_on_reset(self) -> None:
        self._regs[:] = bytes(ADDRESS_SPACE)
        for reg in REGISTER_MAP:
            value = self._reset_overrides.get(reg.name, reg.reset)
            self._regs[reg.address : reg.address + reg.n_bytes] = reg.to_bytes(value)
        for address in self._stuck:
            self._apply_stuck(address)
        self._record_latch("reset")

    def _apply_stuck(self, address: int) -> None:
        mask, forced = self._stuck[address]
        self._regs[address] = (self._regs[address] & ~mask & 0xFF) | forced

    def _field(self, register: str, field: str) -> tuple[int, int, int]:
        reg = REGISTERS[register]
        f = reg.field(field)
        byte_index = reg.n_bytes - 1 - f.lsb // 8
        return reg.address + byte_index, f.lsb % 8, (1 << f.width_bits) - 1

    def _get(self, register: str, field: str) -> int:
        address, shift, mask = self._field(register, field)
        return (self._regs[address] >> shift) & mask

    def _set(self, register: str, field: str, value: int) -> None:
        address, shift, mask = self._field(register, field)
        self._regs[address] = (self._regs[address] & ~(mask << shift) & 0xFF) | (
            (int(value) & mask) << shift
        )
        if address in self._stuck:
            self._apply_stuck(address)

    def _flag_error(self, field: str) -> None:
        self._set("STATUS", field, 1)

    def _read_byte(self, address: int) -> int:
        hit = register_at(address)
        if hit is None:
            self._flag_error("SPI_ADDR_ERR")
            return 0x00
        reg, _ = hit
        if reg.name == "TEMPERATURE":
            value = temperature_c_to_code(self.temperature_c)
        elif reg.name == "STATUS":
            self._set("STATUS", "PLL_LOCK", int(not self._pll_unlocked))
            self._set("STATUS", "OVERTEMP", int(self.temperature_c > OVERTEMPERATURE_THRESHOLD_C))
            value = self._regs[address]
            self._set("STATUS", "SPI_ADDR_ERR", 0)  # sticky flags clear when read
            self._set("STATUS", "SPI_RO_WRITE_ERR", 0)
        else:
            value = self._regs[address]
        return value ^ self._corrupt.get(address, 0)

    def _write_byte(self, address: int, value: int) -> None:
        hit = register_at(address)
        if hit is None:
            self._flag_error("SPI_ADDR_ERR")
            return
        reg, _ = hit
        if reg.access != "rw":
            self._flag_error("SPI_RO_WRITE_ERR")
            return
        self._regs[address] = value & 0xFF
        if address in self._stuck:
            self._apply_stuck(address)
        if reg.name == "INTERFACE_CONFIG" and self._get("INTERFACE_CONFIG", "SOFT_RESET"):
            self._power_on_reset()  # SOFT_RESET self-clears (it is 0 after the reset)
        elif reg.name == "ACTIVE_BEAM":
            self._record_latch("spi")
        elif reg.name == "CONTROL":
            self._record_latch("spi")

    # -- SPI slave port ---------------------------------------------------------------------

    def _end_transaction(self) -> None:
        self._selected = False
        self._header = bytearray()
        self._is_read = False
        self._address = 0
        self._start_address = 0
        self._data = bytearray()
        self._bit_pos = 0
        self._mosi_acc = 0
        self._miso_byte = 0xFF

    def select(self) -> None:
        """Chip select asserted: a new transaction starts."""
        with self._lock:
            self._end_transaction()
            self._selected = True

    def deselect(self) -> None:
        """Chip select released: the transaction ends (a partial byte is discarded)."""
        with self._lock:
            if self._selected and len(self._header) == 2 and self._data:
                kind = "read" if self._is_read else "write"
                self.transactions.append(
                    SpiTransaction(kind, self._start_address, bytes(self._data))
                )
            self._end_transaction()

    def _next_miso(self) -> int:
        """The byte the chip shifts out during the next byte slot of the transaction."""
        if self._unpowered or len(self._header) < 2 or not self._is_read:
            return 0xFF  # not driving: pulled up
        return self._read_byte(self._address & (ADDRESS_SPACE - 1))

    def _complete_byte(self, mosi: int, miso: int) -> None:
        if self._unpowered:
            return
        if len(self._header) < 2:
            self._header.append(mosi)
            if len(self._header) == 2:
                self._is_read = bool(self._header[0] & SPI_READ_FLAG)
                self._address = ((self._header[0] & 0x7F) << 8) | self._header[1]
                self._start_address = self._address
            return
        if self._is_read:
            self._data.append(miso)
        else:
            self._write_byte(self._address & (ADDRESS_SPACE - 1), mosi)
            self._data.append(mosi)
        self._address += 1

    def clock_byte(self, mosi: int) -> int:
        """Clock 8 bits, MSB first; returns the byte shifted out on MISO."""
        with self._lock:
            if not self._selected:
                return 0xFF
            if self._bit_pos == 0:
                miso = self._next_miso()
                self._complete_byte(mosi & 0xFF, miso)
                return miso
            out = 0
            for i in range(7, -1, -1):
                out = (out << 1) | self.clock_bit((mosi >> i) & 1)
            return out

    def clock_bit(self, mosi_bit: int) -> int:
        """Clock one bit; returns the MISO bit (bytes are assembled MSB first)."""
        with self._lock:
            if not self._selected:
                return 1
            if self._bit_pos == 0:
                self._miso_byte = self._next_miso()
            miso = (self._miso_byte >> (7 - self._bit_pos)) & 1
            self._mosi_acc = ((self._mosi_acc << 1) | (mosi_bit & 1)) & 0xFF
            self._bit_pos += 1
            if self._bit_pos == 8:
                self._bit_pos = 0
                self._complete_byte(self._mosi_acc, self._miso_byte)
            return miso

    # -- state for the simulated world ----------------------------------------------------

    def _table(self) -> np.ndarray:
        rows = np.arange(BEAM_TABLE_BEAMS)[:, None] * BEAM_TABLE_STRIDE
        addresses = BEAM_TABLE_BASE + rows + np.arange(BEAM_TABLE_ELEMENTS)[None, :]
        return np.frombuffer(bytes(self._regs), dtype=np.uint8)[addresses]

    @property
    def beam_table(self) -> np.ndarray:
        """Stored phase codes, shape (64 beams, 8 elements), as the shifters would apply them."""
        with self._lock:
            return (self._table() & ((1 << PHASE_CODE_BITS) - 1)).astype(np.int64)

    @property
    def element_enabled(self) -> np.ndarray:
        """Element enables of the stored beams, shape (64, 8), bool."""
        with self._lock:
            return (self._table() & 0x80) != 0

    def beam_weights(self, beam: int) -> np.ndarray:
        """Complex element multipliers of stored beam ``beam``: exp(+j code 2 pi / 64) on the
        enabled elements, unit total power (the convention of ``DftCodebook.weights``)."""
        codes = self.beam_table[beam]
        enabled = self.element_enabled[beam]
        n_on = int(enabled.sum())
        if n_on == 0:
            return np.zeros(BEAM_TABLE_ELEMENTS, dtype=complex)
        phase = codes * (2.0 * np.pi / (1 << PHASE_CODE_BITS))
        return np.where(enabled, np.exp(1j * phase), 0.0) / math.sqrt(n_on)

    @property
    def active_beam(self) -> int:
        with self._lock:
            return self._get("ACTIVE_BEAM", "BEAM")

    @property
    def mode(self) -> str:
        """``"tx"`` or ``"rx"``."""
        with self._lock:
            return "tx" if self._get("CONTROL", "TX_EN") else "rx"

    @property
    def latch_source(self) -> str:
        """``"gpio"`` when the strobe latches beams, else ``"spi"``."""
        with self._lock:
            return "gpio" if self._get("CONTROL", "LATCH_SRC") else "spi"

    @property
    def temperature_c(self) -> float:
        return self._temperature_c

    @temperature_c.setter
    def temperature_c(self, value: float) -> None:
        t = float(value)
        if not math.isfinite(t):
            raise ValueError(f"temperature_c must be finite, got {value!r}")
        self._temperature_c = t

    def register_value(self, register: str | int) -> int:
        """A register's stored value (no read side effects, no injected corruption)."""
        reg = _resolve_register(register)
        with self._lock:
            return int.from_bytes(self._regs[reg.address : reg.address + reg.n_bytes], "big")

    # -- GPIO strobe and latch history --------------------------------------------------------

    def _record_latch(self, source: str) -> None:
        t = -math.inf if source == "reset" and not self._history_t else self._clock()
        self._history_t.append(t)
        self._history_beam.append(self._get("ACTIVE_BEAM", "BEAM"))
        self._history_tx.append(bool(self._get("CONTROL", "TX_EN")))
        self._history_source.append(source)

    def drive_gpio(self, time_s: float, *, beam: int, tx: bool, latch: bool) -> None:
        """Pin levels at ``time_s``: a rising strobe edge latches ``beam`` and TX/RX when
        CONTROL.LATCH_SRC selects the strobe (at the edge's time, on the caller's clock)."""
        with self._lock:
            rising = latch and not self._latch_level
            self._latch_level = bool(latch)
            if not rising or self._unpowered or not self._get("CONTROL", "LATCH_SRC"):
                return
            self._set("ACTIVE_BEAM", "BEAM", int(beam))
            self._set("CONTROL", "TX_EN", int(bool(tx)))
            self._history_t.append(float(time_s))
            self._history_beam.append(self._get("ACTIVE_BEAM", "BEAM"))
            self._history_tx.append(bool(tx))
            self._history_source.append("gpio")

    def drive_gpio_word(self, time_s: float, word: int, pin_map: Any) -> None:
        """A USRP GPIO word as wired by ``pin_map`` (beam bits, TX/RX pin, strobe pin)."""
        beam, tx, latch = BeamPinMap.coerce(pin_map).decode(word)
        self.drive_gpio(time_s, beam=beam, tx=tx, latch=latch)

    @property
    def beam_history(self) -> list[BeamLatch]:
        """Every latch so far, in the order they happened."""
        with self._lock:
            return [
                BeamLatch(t, b, x, s)
                for t, b, x, s in zip(
                    self._history_t,
                    self._history_beam,
                    self._history_tx,
                    self._history_source,
                    strict=True,
                )
            ]

    def beam_at(self, times_s: Any) -> tuple[np.ndarray, np.ndarray]:
        """(beam index, transmit flag) the array held at each of ``times_s`` (any shape).

        A latch at ``t`` is in force from ``t`` on (the < 300 ns settling is not modelled);
        latches are taken in time order.
        """
        t = np.asarray(times_s, dtype=float)
        with self._lock:
            lt = np.asarray(self._history_t, dtype=float)
            order = np.argsort(lt, kind="stable")
            beams = np.asarray(self._history_beam)[order]
            txs = np.asarray(self._history_tx)[order]
            idx = np.searchsorted(lt[order], t, side="right") - 1
        idx = np.maximum(idx, 0)
        return beams[idx], txs[idx]

    # -- faults -------------------------------------------------------------------------------

    def inject(self, fault: str, **params: Any) -> None:
        """Arm a register-level fault (see the module docstring); lasts until cleared."""
        with self._lock:
            if fault == "corrupt_readback":
                register = params.pop("register", None)
                mask = int(params.pop("xor_mask", 0x01))
                if not 0 < mask <= 0xFF:
                    raise ValueError(f"xor_mask must be 1..255, got {mask!r}")
                if register is None:
                    addresses: Iterable[int] = range(
                        BEAM_TABLE_BASE, BEAM_TABLE_BASE + BEAM_TABLE_BEAMS * BEAM_TABLE_STRIDE
                    )
                else:
                    addresses = _resolve_register(register).addresses
                for a in addresses:
                    self._corrupt[a] = mask
            elif fault == "stuck_bit":
                if "register" not in params or "bit" not in params:
                    raise ValueError("stuck_bit needs register= (name or address) and bit= (0..7)")
                reg = _resolve_register(params.pop("register"))
                bit = int(params.pop("bit"))
                value = int(params.pop("value", 1))
                if not 0 <= bit < reg.width_bits or value not in (0, 1):
                    raise ValueError(
                        f"stuck_bit: bit must be 0..{reg.width_bits - 1}, value 0 or 1"
                    )
                address = reg.address + reg.n_bytes - 1 - bit // 8
                mask, forced = self._stuck.get(address, (0, 0))
                b = 1 << (bit % 8)
                self._stuck[address] = (mask | b, (forced & ~b) | (b if value else 0))
                self._apply_stuck(address)
            elif fault == "pll_unlock":
                self._pll_unlocked = True
            elif fault == "unpowered":
                self._unpowered = True
            else:
                raise ValueError(
                    f"unknown beamformer fault {fault!r}; expected one of {list(FAULTS[1:])}"
                )
            if params:
                raise TypeError(f"{fault}: unexpected parameter(s) {sorted(params)}")

    def clear_faults(self) -> None:
        with self._lock:
            self._corrupt.clear()
            self._stuck.clear()
            self._pll_unlocked = False
            self._unpowered = False


# =========================================================================== the FT232H


def _device_descriptor(serial: str | None, bus: int, address: int) -> SimpleNamespace:
    return SimpleNamespace(
        bLength=18,
        bDescriptorType=0x01,
        bcdUSB=0x0200,
        bDeviceClass=0x00,
        bDeviceSubClass=0x00,
        bDeviceProtocol=0x00,
        bMaxPacketSize0=64,
        idVendor=FTDI_VENDOR_ID,
        idProduct=FT232H_PRODUCT_ID,
        bcdDevice=FT232H_BCD_DEVICE,
        iManufacturer=1,
        iProduct=2,
        iSerialNumber=3 if serial else 0,
        bNumConfigurations=1,
        address=address,
        bus=bus,
        port_number=address,
        port_numbers=(address,),
        speed=3,  # libusb: LIBUSB_SPEED_HIGH (480 Mb/s)
    )


_CONFIGURATION = SimpleNamespace(
    bLength=9,
    bDescriptorType=0x02,
    wTotalLength=9 + 9 + 7 + 7,
    bNumInterfaces=1,
    bConfigurationValue=1,
    iConfiguration=0,
    bmAttributes=0x80,  # bus powered
    bMaxPower=45,  # 90 mA, in 2 mA units
    extra_descriptors=[],
)
_INTERFACE = SimpleNamespace(
    bLength=9,
    bDescriptorType=0x04,
    bInterfaceNumber=0,
    bAlternateSetting=0,
    bNumEndpoints=2,
    bInterfaceClass=0xFF,
    bInterfaceSubClass=0xFF,
    bInterfaceProtocol=0xFF,
    iInterface=2,
    extra_descriptors=[],
)
_ENDPOINTS = tuple(
    SimpleNamespace(
        bLength=7,
        bDescriptorType=0x05,
        bEndpointAddress=ep,
        bmAttributes=0x02,  # bulk
        wMaxPacketSize=HIGH_SPEED_PACKET_BYTES,
        bInterval=0,
        bRefresh=0,
        bSynchAddress=0,
        extra_descriptors=[],
    )
    for ep in (BULK_IN_ENDPOINT, BULK_OUT_ENDPOINT)
)


def _pack(desc: SimpleNamespace, fmt: str, fields: tuple[str, ...]) -> bytes:
    return struct.pack(fmt, *(getattr(desc, f) for f in fields))


class Ft232hSim:
    """One FT232H (single MPSSE channel) with a :class:`BeamformerSim` on chip select ADBUS3."""

    def __init__(
        self,
        *,
        serial: str | None = "FT000001",
        beamformer: BeamformerSim | None = None,
        bus: int = 1,
        address: int = 1,
        manufacturer: str = "FTDI",
        product: str = "Single RS232-HS",
    ):
        self._lock = threading.RLock()
        self.serial = serial
        self.beamformer = beamformer if beamformer is not None else BeamformerSim()
        self.device_descriptor = _device_descriptor(serial, bus, address)
        self.strings = {1: manufacturer, 2: product, **({3: serial} if serial else {})}
        self.present = True
        self.configuration = 1
        self._reset_chip()

    def _reset_chip(self) -> None:
        self.beamformer.deselect()  # a reset releases chip select mid-transaction
        self.bitmode = _BITMODE_RESET
        self.bitmode_mask = 0
        self.latency_timer_ms = 16
        self.baud_divisor = (0, 0)  # (wValue, wIndex) of the last SET_BAUDRATE
        self.modem_control = 0
        self.flow_control = 0
        self.line_property = 0
        self.event_char = 0
        self.error_char = 0
        self._to_host = bytearray()
        self._pending = bytearray()
        self._reset_mpsse()

    def _reset_mpsse(self) -> None:
        self.pins_low = (0x00, 0x00)  # (value, direction)
        self.pins_high = (0x00, 0x00)
        self.tck_divisor = 0
        self.clock_divide_by_5 = True
        self.three_phase_clock = False
        self.adaptive_clock = False
        self.loopback = False
        self.drive_zero_mask = 0
        self.clock_edges: set[tuple[str, str]] = set()  # (write edge, read edge) seen
        self._set_cs(False)

    # -- derived quantities ----------------------------------------------------------------

    @property
    def tck_frequency_hz(self) -> float:
        """MPSSE clock: 60 MHz (12 MHz with divide-by-5) / ((1 + divisor) * 2), x 2/3 with
        3-phase clocking (FTDI AN108 sec. 3.8; FT232H datasheet)."""
        base = MPSSE_DIV5_CLOCK_HZ if self.clock_divide_by_5 else MPSSE_CLOCK_HZ
        f = base / ((1 + self.tck_divisor) * 2)
        return f * 2.0 / 3.0 if self.three_phase_clock else f

    @property
    def baudrate(self) -> float:
        """UART baud rate set by the last SET_BAUDRATE request (FTDI AN232B-05 encoding):
        reference 12 MHz when wIndex bit 9 is set (H series) else 3 MHz, divisor = the 14-bit
        integer part plus eighths coded in wValue bits 15:14 and wIndex bit 8."""
        value, index = self.baud_divisor
        code = ((value >> 14) & 0x3) | (((index >> 8) & 0x1) << 2)
        reference = 12e6 if (index >> 9) & 0x1 else 3e6
        divisor = (value & 0x3FFF) + _FRACTION_EIGHTHS[code] / 8.0
        if divisor == 0:
            return reference
        if value & 0x3FFF == 1 and code == 0:
            return reference / 1.5
        return reference / divisor

    # -- chip select -----------------------------------------------------------------------

    def _cs_asserted(self) -> bool:
        value, direction = self.pins_low
        is_output = bool(direction >> CS0_PIN & 1)
        return self.bitmode == _BITMODE_MPSSE and is_output and not (value >> CS0_PIN & 1)

    def _set_cs(self, previously_asserted: bool) -> None:
        now = self._cs_asserted()
        if now and not previously_asserted:
            self.beamformer.select()
        elif previously_asserted and not now:
            self.beamformer.deselect()

    def _do_idle_byte(self) -> int:
        return 0xFF if self.pins_low[0] >> DO_PIN & 1 else 0x00

    # -- faults ----------------------------------------------------------------------------

    def inject(self, fault: str, **params: Any) -> None:
        """``"no_device"`` unplugs the bridge; other faults go to the beamformer."""
        if fault == "no_device":
            if params:
                raise TypeError(f"no_device takes no parameters, got {sorted(params)}")
            with self._lock:
                self.present = False
            return
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; expected one of {list(FAULTS)}")
        self.beamformer.inject(fault, **params)

    def clear_faults(self) -> None:
        """Plug the bridge back in and clear every beamformer fault."""
        with self._lock:
            self.present = True
        self.beamformer.clear_faults()

    def _check_present(self) -> None:
        if not self.present:
            raise _no_device_error()

    # -- control endpoint ------------------------------------------------------------------

    def control(
        self, request_type: int, request: int, value: int, index: int, length: int, data: bytes
    ) -> bytes | int:
        """One control transfer: returns the IN data, or the OUT byte count."""
        with self._lock:
            self._check_present()
            kind = request_type & 0x60
            if kind == 0x00:
                return self._standard_request(request_type, request, value, index, length)
            if kind != 0x40:
                raise _stall_error()
            if request_type & 0x80:
                return self._vendor_in(request, value, index, length)
            self._vendor_out(request, value, index)
            return len(data)

    def _standard_request(
        self, request_type: int, request: int, value: int, index: int, length: int
    ) -> bytes:
        if request == 0x06 and request_type & 0x80:  # GET_DESCRIPTOR
            kind, number = value >> 8, value & 0xFF
            if kind == 0x01:
                reply = self._device_descriptor_bytes()
            elif kind == 0x02 and number == 0:
                reply = self._configuration_bytes()
            elif kind == 0x03 and number == 0:
                reply = struct.pack("<BBH", 4, 0x03, LANGID_EN_US)
            elif kind == 0x03 and number in self.strings:
                text = self.strings[number].encode("utf-16-le")
                reply = bytes((2 + len(text), 0x03)) + text
            else:
                raise _stall_error()
            return reply[:length]
        if request == 0x00 and request_type & 0x80:  # GET_STATUS
            return bytes(2)[:length]
        raise _stall_error()

    def _device_descriptor_bytes(self) -> bytes:
        return _pack(
            self.device_descriptor,
            "<BBHBBBBHHHBBBB",
            ("bLength", "bDescriptorType", "bcdUSB", "bDeviceClass", "bDeviceSubClass",
             "bDeviceProtocol", "bMaxPacketSize0", "idVendor", "idProduct", "bcdDevice",
             "iManufacturer", "iProduct", "iSerialNumber", "bNumConfigurations"),
        )  # fmt: skip

    @staticmethod
    def _configuration_bytes() -> bytes:
        out = _pack(
            _CONFIGURATION,
            "<BBHBBBBB",
            ("bLength", "bDescriptorType", "wTotalLength", "bNumInterfaces",
             "bConfigurationValue", "iConfiguration", "bmAttributes", "bMaxPower"),
        )  # fmt: skip
        out += _pack(
            _INTERFACE,
            "<BBBBBBBBB",
            ("bLength", "bDescriptorType", "bInterfaceNumber", "bAlternateSetting",
             "bNumEndpoints", "bInterfaceClass", "bInterfaceSubClass", "bInterfaceProtocol",
             "iInterface"),
        )  # fmt: skip
        for ep in _ENDPOINTS:
            out += _pack(
                ep, "<BBBBHB",
                ("bLength", "bDescriptorType", "bEndpointAddress", "bmAttributes",
                 "wMaxPacketSize", "bInterval"),
            )  # fmt: skip
        return out

    def _vendor_out(self, request: int, value: int, index: int) -> None:
        if request == _REQ_RESET:
            if value == 0:
                self._to_host.clear()
                self._pending.clear()
            elif value == 1:
                self._pending.clear()  # host-to-chip buffer
            elif value == 2:
                self._to_host.clear()  # chip-to-host buffer
            else:
                raise _stall_error()
        elif request == _REQ_MODEM_CTRL:
            self.modem_control = value
        elif request == _REQ_FLOW_CTRL:
            self.flow_control = index >> 8
        elif request == _REQ_BAUDRATE:
            self.baud_divisor = (value, index)
        elif request == _REQ_DATA:
            self.line_property = value
        elif request == _REQ_EVENT_CHAR:
            self.event_char = value
        elif request == _REQ_ERROR_CHAR:
            self.error_char = value
        elif request == _REQ_SET_LATENCY:
            if not 1 <= value & 0xFF <= 255:
                raise _stall_error()
            self.latency_timer_ms = value & 0xFF
        elif request == _REQ_SET_BITMODE:
            was = self._cs_asserted()
            mode = (value >> 8) & 0xFF
            if mode == _BITMODE_MPSSE and self.bitmode != _BITMODE_MPSSE:
                self._pending.clear()
                self._reset_mpsse()
            self.bitmode, self.bitmode_mask = mode, value & 0xFF
            self._set_cs(was)
        else:
            raise _stall_error()

    def _vendor_in(self, request: int, value: int, index: int, length: int) -> bytes:
        if request == _REQ_POLL_MODEM:
            reply = MODEM_STATUS
        elif request == _REQ_GET_LATENCY:
            reply = bytes((self.latency_timer_ms,))
        elif request == _REQ_READ_PINS:
            reply = bytes((self._pin_levels(self.pins_low),))
        elif request == _REQ_READ_EEPROM:
            reply = b"\xff\xff"  # no EEPROM fitted: blank words
        else:
            raise _stall_error()
        return reply[:length]

    def _pin_levels(self, pins: tuple[int, int]) -> int:
        """Pin levels: outputs as driven, inputs pulled up (MISO idles high)."""
        value, direction = pins
        return (value & direction) | (~direction & 0xFF)

    # -- bulk endpoints --------------------------------------------------------------------

    def bulk_out(self, data: bytes) -> int:
        """Host-to-chip data: MPSSE commands in MPSSE mode, otherwise (UART) dropped."""
        with self._lock:
            self._check_present()
            if self.bitmode == _BITMODE_MPSSE:
                self._pending += data
                self._run_mpsse()
            return len(data)

    def bulk_in(self, max_bytes: int) -> bytes:
        """Chip-to-host packets: modem status then up to 510 payload bytes per 512-byte packet."""
        with self._lock:
            self._check_present()
            out = bytearray()
            while len(out) + 2 <= max_bytes:
                room = min(HIGH_SPEED_PACKET_BYTES, max_bytes - len(out)) - 2
                chunk = self._to_host[:room]
                del self._to_host[:room]
                out += MODEM_STATUS + chunk
                if not self._to_host:
                    break
            return bytes(out)

    # -- MPSSE command processor -----------------------------------------------------------

    @staticmethod
    def _command_length(buf: bytearray, i: int) -> int | None:
        """Bytes in the command at ``buf[i]``, or None until enough bytes have arrived."""
        op = buf[i]
        if op in _FIXED_LENGTH:
            return _FIXED_LENGTH[op]
        if op & 0x80 or not op & 0x70:
            return 1  # bad command
        if op & 0x40:  # TMS: opcode, length, data byte
            return 3
        if op & 0x02:  # bit mode: opcode, length [, data byte]
            return 3 if op & 0x10 else 2
        if not op & 0x10:  # read bytes only: opcode, length lo, length hi
            return 3
        if len(buf) - i < 3:
            return None
        return 3 + buf[i + 1] + (buf[i + 2] << 8) + 1

    def _run_mpsse(self) -> None:
        buf = self._pending
        i = 0
        while i < len(buf):
            n = self._command_length(buf, i)
            if n is None or i + n > len(buf):
                break
            self._execute(bytes(buf[i : i + n]))
            i += n
        del buf[:i]

    def _execute(self, cmd: bytes) -> None:
        op = cmd[0]
        if op in (0x80, 0x82):
            was = self._cs_asserted()
            if op == 0x80:
                self.pins_low = (cmd[1], cmd[2])
            else:
                self.pins_high = (cmd[1], cmd[2])
            self._set_cs(was)
        elif op == 0x81:
            self._to_host.append(self._pin_levels(self.pins_low))
        elif op == 0x83:
            self._to_host.append(self._pin_levels(self.pins_high))
        elif op in (0x84, 0x85):
            self.loopback = op == 0x84
        elif op == 0x86:
            self.tck_divisor = cmd[1] | (cmd[2] << 8)
        elif op in (0x8A, 0x8B):
            self.clock_divide_by_5 = op == 0x8B
        elif op in (0x8C, 0x8D):
            self.three_phase_clock = op == 0x8C
        elif op in (0x96, 0x97):
            self.adaptive_clock = op == 0x96
        elif op == 0x9E:
            self.drive_zero_mask = cmd[1] | (cmd[2] << 8)
        elif op == 0x8E:
            self._shift_bits(self._do_idle_byte(), cmd[1] + 1, lsb_first=False)
        elif op == 0x8F:
            self._shift_bytes(bytes((self._do_idle_byte(),)) * (cmd[1] + (cmd[2] << 8) + 1), False)
        elif op in (0x87, 0x88, 0x89, 0x94, 0x95, 0x9C, 0x9D):
            pass  # send immediate (the sim always answers at once) and wait-on-I/O
        elif op in _FIXED_LENGTH or op & 0x80 or not op & 0x70:
            self._to_host += bytes((BAD_COMMAND, op))
        else:
            self._shift_command(cmd)

    def _shift_command(self, cmd: bytes) -> None:
        op = cmd[0]
        write, read, lsb_first = bool(op & 0x10), bool(op & 0x20), bool(op & 0x08)
        self.clock_edges.add(("-ve" if op & 0x01 else "+ve", "-ve" if op & 0x04 else "+ve"))
        if op & 0x40:  # TMS shifting drives the TMS/CS pin, not SPI data
            if read:
                self._to_host.append(0xFF)
            return
        if op & 0x02:
            out_byte = cmd[2] if write else self._do_idle_byte()
            miso = self._shift_bits(out_byte, cmd[1] + 1, lsb_first=lsb_first)
            if read:
                self._to_host.append(miso)
            return
        n = cmd[1] + (cmd[2] << 8) + 1
        data = cmd[3 : 3 + n] if write else bytes((self._do_idle_byte(),)) * n
        miso = self._shift_bytes(data, lsb_first)
        if read:
            self._to_host += miso

    def _shift_bytes(self, data: bytes, lsb_first: bool) -> bytes:
        """Clock whole bytes through the slave (MSB first on the wire unless ``lsb_first``)."""
        if self.loopback:
            return bytes(data)
        out = bytearray()
        for byte in data:
            wire = _reverse_bits(byte) if lsb_first else byte
            miso = self.beamformer.clock_byte(wire) if self._cs_asserted() else 0xFF
            out.append(_reverse_bits(miso) if lsb_first else miso)
        return bytes(out)

    def _shift_bits(self, byte: int, n_bits: int, *, lsb_first: bool) -> int:
        """Clock ``n_bits`` of ``byte`` (from bit 7 down, or bit 0 up when ``lsb_first``); the
        bits read are returned as the chip packs them (shifted in at bit 0, or at bit 7)."""
        acc = 0
        for k in range(n_bits):
            bit = (byte >> (k if lsb_first else 7 - k)) & 1
            if self.loopback:
                miso = bit
            else:
                miso = self.beamformer.clock_bit(bit) if self._cs_asserted() else 1
            acc = ((acc >> 1) | (miso << 7)) if lsb_first else ((acc << 1) | miso)
        return acc & 0xFF


# =========================================================================== pyusb backend


class _Handle:
    """An open device handle, as pyusb's backends hand them out."""

    def __init__(self, device: Ft232hSim):
        self.device = device
        self.claimed: set[int] = set()


class FtdiUsbBackend(IBackend):
    """A pyusb backend whose bus holds simulated FT232H bridges (see the module docstring)."""

    def __init__(self, devices: Iterable[Ft232hSim] = ()):
        self._lock = threading.RLock()
        self.devices: list[Ft232hSim] = list(devices)

    def add_device(
        self, serial: str | None = "FT000001", *, beamformer: BeamformerSim | None = None
    ) -> Ft232hSim:
        """Plug a new simulated bridge (and its beamformer) into this bus."""
        with self._lock:
            if serial is not None and any(d.serial == serial for d in self.devices):
                raise ValueError(f"a simulated bridge with serial {serial!r} is already on the bus")
            device = Ft232hSim(serial=serial, beamformer=beamformer, address=len(self.devices) + 1)
            self.devices.append(device)
            return device

    def device(self, serial: str) -> Ft232hSim:
        """The simulated bridge with this serial number."""
        for d in self.devices:
            if d.serial == serial:
                return d
        raise KeyError(
            f"no simulated bridge with serial {serial!r}; have {[d.serial for d in self.devices]}"
        )

    # -- enumeration and descriptors --------------------------------------------------------

    def enumerate_devices(self) -> Iterator[Ft232hSim]:
        with self._lock:
            present = [d for d in self.devices if d.present]
        yield from present

    def get_device_descriptor(self, dev: Ft232hSim) -> SimpleNamespace:
        return dev.device_descriptor

    def get_configuration_descriptor(self, dev: Ft232hSim, config: int) -> SimpleNamespace:
        if config != 0:
            raise IndexError(f"configuration index {config} out of range")
        return _CONFIGURATION

    def get_interface_descriptor(
        self, dev: Ft232hSim, intf: int, alt: int, config: int
    ) -> SimpleNamespace:
        if (config, intf, alt) != (0, 0, 0):
            raise IndexError(f"no interface {intf} alt {alt} in configuration {config}")
        return _INTERFACE

    def get_endpoint_descriptor(
        self, dev: Ft232hSim, ep: int, intf: int, alt: int, config: int
    ) -> SimpleNamespace:
        if (config, intf, alt) != (0, 0, 0) or not 0 <= ep < len(_ENDPOINTS):
            raise IndexError(f"no endpoint {ep} on interface {intf}")
        return _ENDPOINTS[ep]

    def get_parent(self, dev: Ft232hSim) -> None:
        return None

    # -- handles, configuration, interfaces -------------------------------------------------

    def open_device(self, dev: Ft232hSim) -> _Handle:
        dev._check_present()
        return _Handle(dev)

    def close_device(self, dev_handle: _Handle) -> None:
        dev_handle.claimed.clear()

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        dev_handle.device._check_present()
        if config_value not in (0, 1):
            raise _stall_error()
        dev_handle.device.configuration = config_value

    def get_configuration(self, dev_handle: _Handle) -> int:
        dev_handle.device._check_present()
        return dev_handle.device.configuration

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        if (intf, altsetting) != (0, 0):
            raise _stall_error()

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev_handle.device._check_present()
        if intf != 0:
            raise usb.core.USBError("Entity not found", -5, errno.ENOENT)
        dev_handle.claimed.add(intf)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev_handle.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        return False

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        return None

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        return None

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        dev_handle.device._check_present()

    def reset_device(self, dev_handle: _Handle) -> None:
        dev = dev_handle.device
        with dev._lock:
            dev._check_present()
            dev._reset_chip()

    # -- transfers --------------------------------------------------------------------------

    def bulk_write(self, dev_handle: _Handle, ep: int, intf: int, data: array, timeout: int) -> int:
        if ep != BULK_OUT_ENDPOINT:
            raise _stall_error()
        return dev_handle.device.bulk_out(bytes(data))

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff: array, timeout: int) -> int:
        if ep != BULK_IN_ENDPOINT:
            raise _stall_error()
        payload = dev_handle.device.bulk_in(len(buff) * buff.itemsize)
        buff[: len(payload)] = array("B", payload)
        return len(payload)

    def ctrl_transfer(
        self,
        dev_handle: _Handle,
        bmRequestType: int,
        bRequest: int,
        wValue: int,
        wIndex: int,
        data: array,
        timeout: int,
    ) -> int:
        length = len(data) * data.itemsize
        reply = dev_handle.device.control(
            bmRequestType, bRequest, wValue, wIndex, length, bytes(data)
        )
        if isinstance(reply, int):
            return reply
        data[: len(reply)] = array("B", reply)
        return len(reply)


# =========================================================================== pyftdi hook

_default_backend: FtdiUsbBackend | None = None


def get_backend() -> FtdiUsbBackend:
    """The module's backend, as pyftdi's ``UsbTools._load_backend`` calls it (one per process)."""
    global _default_backend
    if _default_backend is None:
        _default_backend = FtdiUsbBackend()
    return _default_backend


@contextmanager
def installed_in_pyftdi(backend: FtdiUsbBackend | None = None) -> Iterator[FtdiUsbBackend]:
    """Make pyftdi itself enumerate through ``backend`` (``UsbTools.BACKENDS``) for a while.

    pyftdi caches enumerated devices and open handles per (VID, PID); the cache is flushed on
    entry and exit so simulated and real devices never mix.
    """
    global _default_backend
    from pyftdi.usbtools import UsbTools

    with UsbTools.Lock:
        saved = (UsbTools.BACKENDS, _default_backend)
        _default_backend = backend if backend is not None else FtdiUsbBackend()
        UsbTools.BACKENDS = (__name__,)
        UsbTools.flush_cache()
    try:
        yield _default_backend
    finally:
        with UsbTools.Lock:
            UsbTools.release_all_devices(Ft232hSim)
            UsbTools.BACKENDS, _default_backend = saved
            UsbTools.flush_cache()
