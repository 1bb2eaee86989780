"""The bistatic system's 8-element phased array: beam tables over USB-SPI, beam strobes over GPIO.

Hardware (angle-based-slam-5g-mmwave, sec. III-A/III-B): each node carries an mmPSA-1808, a
linear array of eight elements with one RF chain and a 6-bit phase shifter per element
(Delta psi = 5.625 deg), TDD, beam switching in under 300 ns. The beam index is switched by the
USRP-RIO's front-panel GPIO, in step with the SSB resources. The codebook itself (the DFT beams
of :class:`instruments.codebook.DftCodebook`, re-exported here) is written once into the
array's beam table over a configuration bus; during a sweep only a beam *index* travels, on
GPIO pins, and a strobe edge makes the array switch.

Two paths, two transports
-------------------------
* **Configuration (slow, SPI).** An FT232H USB-SPI bridge (MPSSE engine) driven by pyftdi,
  which talks to the chip through pyusb. :class:`PyftdiSpiLink` is the :class:`SpiLink`
  implementation; its URL is the config's ``bridge`` string (``ftdi://ftdi:232h:SERIAL/1``).
* **Real time (fast, GPIO).** :meth:`PhasedArray.gpio_word` / :meth:`PhasedArray.beam_words`
  compute the front-panel GPIO words from the pin map, :meth:`PhasedArray.schedule_beams` hands
  timed words to the USRP driver (``usrp.schedule_gpio_words(words, mask)``), so the beam changes
  on a known sample.

Simulation hook (ARCHITECTURE.md, "simulation principle"). pyftdi finds devices through pyusb; its
own hook is the class attribute ``pyftdi.usbtools.UsbTools.BACKENDS`` (module names whose
``get_backend()`` is called, the mechanism pyftdi's test suite uses with its virtual backend).
That is process-wide, so :class:`PhasedArray` also takes a ``backend`` (any
``usb.backend.IBackend``): the bridge URL is then resolved against that backend's devices
(``usb.core.find(backend=...)``) and the device handed to ``SpiController.configure(device)``,
so everything below -- pyftdi's FTDI vendor requests, MPSSE set-up, SPI framing -- is the code
that runs on the bench. ``sims.ftdi_usb_sim`` provides such a backend; it also works through
``UsbTools.BACKENDS``.

The register map (mmsense map for an mmPSA-1808-class array)
-------------------------------------------------------------
The real mmPSA-1808 register interface is proprietary. :data:`REGISTER_MAP` is the *mmsense*
map, modelled on a typical SPI beamformer IC (the style of ADI's ADAR1000): a transaction is
CS-framed; the first two bytes are the instruction, ``R/W`` in the MSB of the first byte
(1 = read) then a 15-bit register address, MSB first; then data, 8 bits per address, MSB first,
SPI mode 0. More than one data byte streams through ascending addresses (a 16-bit register is
big-endian, its MSB at the lower address). A lab with the vendor's map replaces the table (and
the constants next to it); the driver and the simulator both read it, so it is the single source
of truth.

==========  ================  ======  ==================================================
address     register          access  contents
==========  ================  ======  ==================================================
0x000       INTERFACE_CONFIG  rw      SOFT_RESET (bit 0, self-clearing)
0x004-005   CHIP_ID           ro      16-bit chip identifier (0x1808)
0x006       CHIP_REVISION     ro      silicon/firmware revision
0x00A       SCRATCH           rw      scratch pad for link tests
0x010       CONTROL           rw      TX_EN (bit 0: 1 = transmit), LATCH_SRC (bit 1: 0 = SPI,
                                      1 = GPIO strobe)
0x011       ACTIVE_BEAM       rw      BEAM (bits 5:0): the beam applied; a write latches it
0x012       STATUS            rc      PLL_LOCK, OVERTEMP (live); SPI_ADDR_ERR, SPI_RO_WRITE_ERR
                                      (sticky, cleared by reading)
0x014       TEMPERATURE       ro      8-bit die temperature code, T = -40 C + 0.5 C * code
0x100-2FF   BEAMbb_ELn        rw      beam table: 64 beams x 8 elements at 0x100 + 8 b + n;
                                      PHASE (bits 5:0, phase code, advance code*5.625 deg),
                                      EN (bit 7, element on)
==========  ================  ======  ==================================================

Latching. A write to ACTIVE_BEAM applies that beam at once (the SPI latch). With
``LATCH_SRC = 1`` the array also latches the beam index on its GPIO beam pins (and the TX/RX
pin, into TX_EN) at every rising edge of the strobe pin; with ``LATCH_SRC = 0`` the strobe is
ignored. After a latch the array settles within :data:`BEAM_SWITCH_TIME_S` (paper III-B), so a
beam schedule places the strobe edge at least that long before the SSB it is meant for.
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable
from urllib.parse import urlsplit

import numpy as np
import usb.core
import usb.util
from pyftdi.ftdi import Ftdi, FtdiError
from pyftdi.misc import to_int
from pyftdi.spi import SpiController, SpiIOError
from pyftdi.usbtools import UsbToolsError
from usb.backend import IBackend

from instruments.base import (
    BadReply,
    Instrument,
    InstrumentDisconnected,
    InstrumentError,
    InstrumentTimeout,
)
from instruments.checks import finite, positive
from instruments.codebook import DftCodebook

__all__ = [
    "BEAM_SWITCH_TIME_S",
    "CHIP_ID_MMPSA1808",
    "DEFAULT_LATCH_HOLD_S",
    "DEFAULT_LATCH_SETUP_S",
    "DEFAULT_SPI_FREQUENCY_HZ",
    "GPIO_PIN_COUNT",
    "REGISTERS",
    "REGISTER_MAP",
    "BeamPinMap",
    "BitField",
    "ChipInfo",
    "DftCodebook",
    "PhasedArray",
    "PyftdiSpiLink",
    "Register",
    "RegisterMismatch",
    "SpiLink",
    "VerificationError",
    "beam_element_register",
    "register_at",
    "spi_read_instruction",
    "spi_write_frame",
    "temperature_c_to_code",
    "temperature_code_to_c",
]

log = logging.getLogger("mmsense.instruments.phased_array")

# =========================================================================== register map

#: Access modes: read-only, read/write, read-only with sticky flags that clear when read.
ACCESS_MODES = ("ro", "rw", "rc")
#: MSB of the first instruction byte: 1 = read, 0 = write.
SPI_READ_FLAG = 0x80
#: Register addresses are 15 bits (the instruction's 16 bits minus the R/W flag).
ADDRESS_BITS = 15
ADDRESS_SPACE = 1 << ADDRESS_BITS

#: The chip identifier the mmsense map assigns to an mmPSA-1808-class beamformer.
CHIP_ID_MMPSA1808 = 0x1808
CHIP_REVISION_DEFAULT = 0x01

#: Beam table geometry: 64 stored beams x 8 elements, 6-bit phase codes.
BEAM_TABLE_BASE = 0x100
BEAM_TABLE_BEAMS = 64
BEAM_TABLE_ELEMENTS = 8
BEAM_TABLE_STRIDE = 8
PHASE_CODE_BITS = 6

#: TEMPERATURE register: T [deg C] = offset + lsb * code (8-bit code, -40 .. +87.5 deg C).
TEMPERATURE_OFFSET_C = -40.0
TEMPERATURE_LSB_C = 0.5
#: STATUS.OVERTEMP is set above this die temperature.
OVERTEMPERATURE_THRESHOLD_C = 85.0

#: The array settles on a new beam within this time after the latch (paper sec. III-B).
BEAM_SWITCH_TIME_S = 300e-9


@dataclass(frozen=True)
class BitField:
    """A named group of bits inside a register: bits ``lsb .. lsb + width_bits - 1``."""

    name: str
    lsb: int
    width_bits: int
    doc: str = ""

    @property
    def mask(self) -> int:
        """The field's bits in place (e.g. 0x3F for bits 5:0)."""
        return ((1 << self.width_bits) - 1) << self.lsb

    def extract(self, register_value: int) -> int:
        """The field's value out of a whole register value."""
        return (int(register_value) & self.mask) >> self.lsb

    def insert(self, register_value: int, field_value: int) -> int:
        """``register_value`` with this field replaced by ``field_value`` (range-checked)."""
        v = int(field_value)
        if not 0 <= v < (1 << self.width_bits):
            raise ValueError(
                f"field {self.name}: {field_value!r} does not fit in {self.width_bits} bit(s)"
            )
        return (int(register_value) & ~self.mask) | (v << self.lsb)


@dataclass(frozen=True)
class Register:
    """One register of the beamformer's SPI map.

    ``width_bits`` is a multiple of 8; a register wider than a byte occupies
    ``width_bits // 8`` consecutive addresses starting at ``address``, most significant byte
    first. ``reset`` is the power-on value.
    """

    name: str
    address: int
    width_bits: int
    access: str
    fields: tuple[BitField, ...] = ()
    reset: int = 0
    doc: str = ""

    def __post_init__(self) -> None:
        if self.width_bits <= 0 or self.width_bits % 8:
            raise ValueError(f"{self.name}: width_bits must be a multiple of 8")
        if not 0 <= self.address <= ADDRESS_SPACE - self.n_bytes:
            raise ValueError(f"{self.name}: address 0x{self.address:X} outside 15-bit space")
        if self.access not in ACCESS_MODES:
            raise ValueError(f"{self.name}: access {self.access!r} not in {ACCESS_MODES}")
        used = 0
        for f in self.fields:
            if f.lsb < 0 or f.lsb + f.width_bits > self.width_bits or used & f.mask:
                raise ValueError(f"{self.name}: field {f.name} overlaps or overflows")
            used |= f.mask
        if not 0 <= self.reset < (1 << self.width_bits):
            raise ValueError(f"{self.name}: reset value does not fit")

    @property
    def n_bytes(self) -> int:
        return self.width_bits // 8

    @property
    def addresses(self) -> range:
        """Byte addresses this register occupies."""
        return range(self.address, self.address + self.n_bytes)

    def field(self, name: str) -> BitField:
        """The field called ``name``; KeyError lists the register's fields."""
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(
            f"{self.name} has no field {name!r}; fields: {[f.name for f in self.fields]}"
        )

    def decode(self, value: int) -> dict[str, int]:
        """Every field's value out of a register value."""
        return {f.name: f.extract(value) for f in self.fields}

    def encode(self, base: int = 0, **field_values: int) -> int:
        """``base`` with the named fields replaced."""
        value = int(base)
        for name, v in field_values.items():
            value = self.field(name).insert(value, v)
        return value

    def to_bytes(self, value: int) -> bytes:
        """The register value as it travels on SPI (big-endian, ``n_bytes`` long)."""
        return int(value).to_bytes(self.n_bytes, "big")


_ELEMENT_FIELDS = (
    BitField("PHASE", 0, PHASE_CODE_BITS, "phase code; the shifter advances code * 5.625 deg"),
    BitField("EN", 7, 1, "element enabled (PA/LNA of this channel on)"),
)

#: The mmsense register map of an mmPSA-1808-class beamformer (see the module docstring).
REGISTER_MAP: tuple[Register, ...] = (
    Register(
        "INTERFACE_CONFIG",
        0x000,
        8,
        "rw",
        (BitField("SOFT_RESET", 0, 1, "1: reset every register to its power-on value"),),
        doc="SPI interface configuration",
    ),
    Register("CHIP_ID", 0x004, 16, "ro", reset=CHIP_ID_MMPSA1808, doc="chip identifier"),
    Register("CHIP_REVISION", 0x006, 8, "ro", reset=CHIP_REVISION_DEFAULT, doc="revision"),
    Register("SCRATCH", 0x00A, 8, "rw", doc="scratch pad: any value, read back unchanged"),
    Register(
        "CONTROL",
        0x010,
        8,
        "rw",
        (
            BitField("TX_EN", 0, 1, "1: transmit mode, 0: receive mode"),
            BitField("LATCH_SRC", 1, 1, "0: SPI only, 1: GPIO strobe also latches the beam"),
        ),
        doc="mode and latch source",
    ),
    Register(
        "ACTIVE_BEAM",
        0x011,
        8,
        "rw",
        (BitField("BEAM", 0, 6, "beam table entry applied to the elements"),),
        doc="a write latches the beam immediately; reads give the beam applied",
    ),
    Register(
        "STATUS",
        0x012,
        8,
        "rc",
        (
            BitField("PLL_LOCK", 0, 1, "LO PLL of the array module locked (live)"),
            BitField("OVERTEMP", 1, 1, "die above the over-temperature threshold (live)"),
            BitField("SPI_ADDR_ERR", 4, 1, "an access hit an unmapped address (sticky)"),
            BitField("SPI_RO_WRITE_ERR", 5, 1, "a write hit a read-only register (sticky)"),
        ),
        doc="lock and error flags; sticky flags clear when STATUS is read",
    ),
    Register(
        "TEMPERATURE",
        0x014,
        8,
        "ro",
        doc="die temperature code: T = -40 C + 0.5 C * code",
    ),
    *(
        Register(
            f"BEAM{b:02d}_EL{n}",
            BEAM_TABLE_BASE + BEAM_TABLE_STRIDE * b + n,
            8,
            "rw",
            _ELEMENT_FIELDS,
            doc=f"beam table: beam {b}, element {n}",
        )
        for b in range(BEAM_TABLE_BEAMS)
        for n in range(BEAM_TABLE_ELEMENTS)
    ),
)


def _index_map(
    table: Sequence[Register],
) -> tuple[dict[str, Register], dict[int, tuple[Register, int]]]:
    by_name: dict[str, Register] = {}
    by_address: dict[int, tuple[Register, int]] = {}
    for reg in table:
        if reg.name in by_name:
            raise ValueError(f"register name {reg.name} appears twice in the map")
        by_name[reg.name] = reg
        for i, a in enumerate(reg.addresses):
            if a in by_address:
                raise ValueError(
                    f"address 0x{a:03X} claimed by {by_address[a][0].name} and {reg.name}"
                )
            by_address[a] = (reg, i)
    return by_name, by_address


#: The registers of :data:`REGISTER_MAP` by name.
REGISTERS: Mapping[str, Register]
REGISTERS, _BY_ADDRESS = _index_map(REGISTER_MAP)


def register_at(address: int) -> tuple[Register, int] | None:
    """The register holding byte ``address`` and the byte's index in it (0 = MSB), or None."""
    return _BY_ADDRESS.get(int(address))


def beam_element_register(beam: int, element: int) -> Register:
    """The beam-table register of ``element`` in stored beam ``beam``."""
    if not 0 <= beam < BEAM_TABLE_BEAMS or not 0 <= element < BEAM_TABLE_ELEMENTS:
        raise ValueError(
            f"beam {beam!r}, element {element!r} outside the {BEAM_TABLE_BEAMS} x "
            f"{BEAM_TABLE_ELEMENTS} beam table"
        )
    return REGISTERS[f"BEAM{beam:02d}_EL{element}"]


def temperature_code_to_c(code: int) -> float:
    """TEMPERATURE register code to die temperature: T = -40 C + 0.5 C * code."""
    c = int(code)
    if not 0 <= c <= 0xFF:
        raise ValueError(f"temperature code {code!r} is not an 8-bit value")
    return TEMPERATURE_OFFSET_C + TEMPERATURE_LSB_C * c


def temperature_c_to_code(temperature_c: float) -> int:
    """Die temperature to the nearest TEMPERATURE code, clipped to the 8-bit range."""
    t = finite("temperature_c", temperature_c, "deg C")
    return int(min(max(round((t - TEMPERATURE_OFFSET_C) / TEMPERATURE_LSB_C), 0), 0xFF))


def _check_address(address: int, n_bytes: int) -> int:
    a = int(address)
    if not 0 <= a or a + max(n_bytes, 1) > ADDRESS_SPACE:
        raise ValueError(f"register address 0x{a:X} (+{n_bytes} bytes) outside 15-bit space")
    return a


def spi_read_instruction(address: int) -> bytes:
    """The two instruction bytes of a read starting at ``address`` (R/W flag set)."""
    a = _check_address(address, 1)
    return bytes((SPI_READ_FLAG | (a >> 8), a & 0xFF))


def spi_write_frame(address: int, data: bytes) -> bytes:
    """A complete write transaction: instruction (R/W clear) then the data bytes."""
    a = _check_address(address, len(data))
    return bytes((a >> 8, a & 0xFF)) + bytes(data)


def _contiguous_runs(values: Mapping[int, int]) -> list[tuple[int, bytes]]:
    """Group ``{address: byte}`` into (start, data) runs of consecutive addresses."""
    runs: list[tuple[int, bytearray]] = []
    for a in sorted(values):
        if runs and runs[-1][0] + len(runs[-1][1]) == a:
            runs[-1][1].append(values[a])
        else:
            runs.append((a, bytearray((values[a],))))
    return [(a, bytes(d)) for a, d in runs]


# =========================================================================== errors


class RegisterMismatch(NamedTuple):
    """One register whose read-back differs from what was written."""

    register: str
    address: int
    expected: int
    read: int

    def __str__(self) -> str:
        return (
            f"{self.register} @0x{self.address:03X}: wrote 0x{self.expected:02X}, "
            f"read 0x{self.read:02X}"
        )


class VerificationError(InstrumentError):
    """A read-back of the beam table does not match the codebook (``mismatches`` lists it)."""

    def __init__(
        self,
        message: str,
        *,
        mismatches: Sequence[RegisterMismatch],
        instrument: str = "?",
        command: str | None = None,
    ):
        self.mismatches = tuple(mismatches)
        super().__init__(message, instrument=instrument, command=command)

    def to_record(self) -> dict[str, Any]:
        record = super().to_record()
        record["mismatches"] = [m._asdict() for m in self.mismatches]
        return record


# =========================================================================== SPI link

#: FT232H MPSSE clock ceiling (60 MHz / 2).
MAX_SPI_FREQUENCY_HZ = 30e6
DEFAULT_SPI_FREQUENCY_HZ = 5e6
DEFAULT_USB_TIMEOUT_S = 2.0


@runtime_checkable
class SpiLink(Protocol):
    """A chip-select-framed SPI link to one device.

    ``exchange`` asserts CS, clocks ``out`` to the device, then clocks ``readlen`` more bytes
    in from it (half duplex), and releases CS. Implementations raise
    :class:`~instruments.base.InstrumentError` subclasses; ``resource`` names the link.
    """

    resource: str

    def exchange(self, out: bytes, readlen: int) -> bytes: ...

    def close(self) -> None: ...


def _translate_usb_error(exc: BaseException, resource: str, command: str) -> InstrumentError:
    """A pyftdi/pyusb failure as the mmsense error a campaign runner understands."""
    text = str(exc)
    if isinstance(exc, usb.core.USBTimeoutError) or "timed out" in text.lower():
        return InstrumentTimeout(
            f"USB transfer timed out: {text}", instrument=resource, command=command
        )
    return InstrumentDisconnected(
        f"USB-SPI bridge {resource!r} failed: {text}", instrument=resource, command=command
    )


class _FtdiUrl(NamedTuple):
    vendor: int
    product: int | None
    serial: str | None
    index: int
    bus_address: tuple[int, int] | None
    interface: int


def _parse_ftdi_url(url: str) -> _FtdiUrl:
    """Split a pyftdi URL, ``ftdi://vendor:product[:serial|:index|:bus:address]/interface``
    (pyftdi's syntax: names from pyftdi's tables or numbers; an index counts from 1)."""
    if not isinstance(url, str):
        raise TypeError(f"bridge must be a pyftdi URL string, got {type(url).__name__}")
    parts = urlsplit(url)
    if parts.scheme != Ftdi.SCHEME or not parts.path.strip("/") or url.rstrip().endswith("?"):
        raise ValueError(f"bridge {url!r} is not a pyftdi device URL like 'ftdi://ftdi:232h/1'")
    specs = [*parts.netloc.split(":"), "", ""]
    try:
        interface = to_int(parts.path.strip("/"))
        vendor = Ftdi.VENDOR_IDS.get(specs[0]) or to_int(specs[0]) or Ftdi.FTDI_VENDOR
        product = Ftdi.PRODUCT_IDS.get(vendor, {}).get(specs[1]) or to_int(specs[1]) or None
        locators = [s for s in parts.netloc.split(":")[2:] if s]
        serial, index, bus_address = None, 0, None
        if len(locators) >= 2:
            bus_address = (int(locators[0], 16), int(locators[1], 16))
        elif locators:
            try:
                number = to_int(locators[0])
            except ValueError:
                serial = locators[0]
            else:
                if number > 255:
                    serial = locators[0]
                else:
                    index = max(number - 1, 0)
    except ValueError:
        raise ValueError(
            f"bridge {url!r}: cannot parse vendor:product[:serial|:index|:bus:address]/interface"
        ) from None
    return _FtdiUrl(vendor, product, serial, index, bus_address, max(interface, 1))


def _find_usb_device(url: str, backend: IBackend) -> tuple[usb.core.Device, int]:
    """Resolve a pyftdi URL against one pyusb backend's devices (serial, index or bus:address
    as pyftdi selects them); InstrumentDisconnected names the URL when nothing matches."""
    spec = _parse_ftdi_url(url)
    criteria: dict[str, int] = {"idVendor": spec.vendor}
    if spec.product:
        criteria["idProduct"] = spec.product
    devices = list(usb.core.find(find_all=True, backend=backend, **criteria) or [])
    if spec.serial is not None:
        devices = [
            d
            for d in devices
            if d.iSerialNumber and usb.util.get_string(d, d.iSerialNumber) == spec.serial
        ]
    if spec.bus_address is not None:
        devices = [d for d in devices if (d.bus, d.address) == spec.bus_address]
    if spec.index >= len(devices):
        raise InstrumentDisconnected(
            f"no USB device matches bridge URL {url!r} ({len(devices)} candidate(s) "
            f"for {spec.vendor:04x}:{spec.product or 0:04x})",
            instrument=url,
        )
    return devices[spec.index], spec.interface


class PyftdiSpiLink:
    """SPI over an FTDI MPSSE bridge with pyftdi: ``SpiController().configure(url)``, ``get_port``.

    ``backend``: a ``usb.backend.IBackend`` to find the bridge with instead of pyftdi's own
    (libusb) lookup; the URL is resolved against it and the ``usb.core.Device`` is passed to
    ``SpiController.configure``. ``timeout_s`` bounds every USB transfer.
    """

    def __init__(
        self,
        url: str,
        *,
        frequency_hz: float = DEFAULT_SPI_FREQUENCY_HZ,
        cs: int = 0,
        spi_mode: int = 0,
        backend: IBackend | None = None,
        timeout_s: float = DEFAULT_USB_TIMEOUT_S,
    ):
        _parse_ftdi_url(url)  # bad syntax is a ValueError before any USB traffic
        if backend is not None and not isinstance(backend, IBackend):
            raise TypeError(f"backend must be a usb.backend.IBackend, got {type(backend).__name__}")
        f = positive("spi frequency_hz", frequency_hz, "Hz")
        if f > MAX_SPI_FREQUENCY_HZ:
            raise ValueError(
                f"spi frequency {frequency_hz!r} Hz outside (0, {MAX_SPI_FREQUENCY_HZ:g}] Hz"
            )
        self.resource = url
        self.timeout_s = positive("timeout_s", timeout_s, "s")
        self._device: usb.core.Device | None = None
        self._controller = SpiController(cs_count=cs + 1)
        timeout_ms = max(1, round(self.timeout_s * 1e3))
        self._controller.ftdi.timeouts = (timeout_ms, timeout_ms)
        command = f"open {url} (SPI mode {spi_mode}, {f:g} Hz)"
        try:
            if backend is None:
                self._controller.configure(url, frequency=f)
            else:
                self._device, interface = _find_usb_device(url, backend)
                self._controller.configure(self._device, interface=interface, frequency=f)
            self._port = self._controller.get_port(cs=cs, freq=f, mode=spi_mode)
        except InstrumentError:
            self.close()
            raise
        except (
            FtdiError,
            SpiIOError,
            UsbToolsError,
            usb.core.USBError,
            OSError,
            ValueError,
        ) as exc:
            # ValueError: pyftdi's 'No backend available' (no libusb on this host)
            self.close()
            raise InstrumentDisconnected(
                f"cannot open USB-SPI bridge {url!r}: {exc}", instrument=url, command=command
            ) from exc
        self.frequency_hz = f

    def exchange(self, out: bytes, readlen: int) -> bytes:
        """One CS-framed half-duplex transaction: write ``out``, then read ``readlen`` bytes."""
        command = f"spi out={bytes(out).hex()} readlen={readlen}"
        if self._controller is None or not self._controller.configured:
            raise InstrumentDisconnected(
                "SPI link is closed", instrument=self.resource, command=command
            )
        try:
            data = bytes(self._port.exchange(bytes(out), int(readlen)))
        except (FtdiError, SpiIOError, usb.core.USBError, OSError) as exc:
            raise _translate_usb_error(exc, self.resource, command) from exc
        if len(data) != readlen:
            raise InstrumentTimeout(
                f"short SPI read: {len(data)} of {readlen} bytes",
                instrument=self.resource,
                command=command,
                reply=data.hex(),
            )
        return data

    def close(self) -> None:
        """Release the bridge (pyftdi resets the MPSSE port). Safe to call twice."""
        controller, self._controller = getattr(self, "_controller", None), None
        if controller is not None:
            try:
                controller.close()
            except (FtdiError, SpiIOError, usb.core.USBError, OSError) as exc:
                log.warning("%s: error while closing the SPI bridge: %s", self.resource, exc)
        device, self._device = self._device, None
        if device is not None:  # found through our backend: pyftdi does not track it
            usb.util.dispose_resources(device)


# =========================================================================== GPIO pin map

#: Front-panel GPIO pins of an X310-class USRP (bank FP0, pins 0..11).
GPIO_PIN_COUNT = 12
#: Default data set-up before, and minimum hold after, the strobe's rising edge.
DEFAULT_LATCH_SETUP_S = 100e-9
DEFAULT_LATCH_HOLD_S = 100e-9


def _pin(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{what} must be an integer GPIO pin number, got {value!r}")
    if not 0 <= int(value) < GPIO_PIN_COUNT:
        raise ValueError(f"{what} = {value} is not a GPIO pin 0..{GPIO_PIN_COUNT - 1}")
    return int(value)


@dataclass(frozen=True)
class BeamPinMap:
    """Which USRP GPIO pins carry the beam index (LSB first), the TX/RX select and the strobe.

    Electrical convention: bit ``i`` of the beam index drives pin ``beam_bits[i]``; the TX/RX
    pin is high for transmit; the array latches on the strobe's rising edge.
    """

    beam_bits: tuple[int, ...]
    tx_rx: int
    latch: int

    def __post_init__(self) -> None:
        if isinstance(self.beam_bits, str | bytes) or not isinstance(self.beam_bits, Iterable):
            raise TypeError(f"beam_bits must be a sequence of pin numbers, got {self.beam_bits!r}")
        bits = tuple(_pin(p, f"beam_bits[{i}]") for i, p in enumerate(self.beam_bits))
        if not bits:
            raise ValueError("beam_bits must name at least one pin")
        object.__setattr__(self, "beam_bits", bits)
        pins = [*bits, _pin(self.tx_rx, "tx_rx"), _pin(self.latch, "latch")]
        if len(set(pins)) != len(pins):
            raise ValueError(
                f"GPIO pins must be distinct, got beam_bits={bits}, tx_rx={self.tx_rx}, "
                f"latch={self.latch}"
            )

    @classmethod
    def coerce(cls, pin_map: Any) -> BeamPinMap:
        """A pin map from a BeamPinMap, an object or mapping with ``beam_bits``/``tx_rx``/``latch``
        (e.g. the config's ``GpioPinMap``), or a 3-sequence ``(beam_bits, tx_rx, latch)``."""
        if isinstance(pin_map, cls):
            return pin_map
        if isinstance(pin_map, Mapping):
            try:
                return cls(tuple(pin_map["beam_bits"]), pin_map["tx_rx"], pin_map["latch"])
            except KeyError as exc:
                raise ValueError(
                    f"pin_map mapping lacks {exc}; expected beam_bits, tx_rx, latch"
                ) from None
        if all(hasattr(pin_map, a) for a in ("beam_bits", "tx_rx", "latch")):
            return cls(tuple(pin_map.beam_bits), pin_map.tx_rx, pin_map.latch)
        if isinstance(pin_map, Sequence) and not isinstance(pin_map, str) and len(pin_map) == 3:
            bits, tx_rx, latch = pin_map
            if isinstance(bits, str) or not isinstance(bits, Iterable):
                raise TypeError(f"pin_map[0] (beam_bits) must be a sequence of pins, got {bits!r}")
            return cls(tuple(bits), tx_rx, latch)
        raise TypeError(
            f"pin_map must be (beam_bits, tx_rx, latch) or have those attributes, got {pin_map!r}"
        )

    @property
    def max_beams(self) -> int:
        """How many beam indices the beam pins can carry."""
        return 1 << len(self.beam_bits)

    @property
    def mask(self) -> int:
        """Every pin the array uses, as a GPIO bit mask."""
        m = (1 << self.tx_rx) | (1 << self.latch)
        for p in self.beam_bits:
            m |= 1 << p
        return m

    def word(self, beam: int, *, tx: bool, latch: bool) -> int:
        """The GPIO word driving ``beam`` on the beam pins, TX/RX and strobe levels."""
        if isinstance(beam, bool) or not isinstance(beam, numbers.Integral):
            raise TypeError(f"beam must be an integer, got {beam!r}")
        if not 0 <= beam < self.max_beams:
            raise ValueError(f"beam {beam} needs more than the {len(self.beam_bits)} beam pins")
        if not isinstance(tx, bool) or not isinstance(latch, bool):
            raise TypeError(f"tx and latch must be True or False, got {tx!r}, {latch!r}")
        w = sum(1 << p for i, p in enumerate(self.beam_bits) if (int(beam) >> i) & 1)
        return w | (int(tx) << self.tx_rx) | (int(latch) << self.latch)

    def decode(self, word: int) -> tuple[int, bool, bool]:
        """(beam, tx, latch) carried by a GPIO word (the inverse of :meth:`word`)."""
        w = int(word)
        beam = sum(((w >> p) & 1) << i for i, p in enumerate(self.beam_bits))
        return beam, bool((w >> self.tx_rx) & 1), bool((w >> self.latch) & 1)


def strobe_sequence(
    events: Sequence[tuple[float, int]],
    pin_map: BeamPinMap,
    *,
    tx: bool,
    setup_s: float = DEFAULT_LATCH_SETUP_S,
    hold_s: float = DEFAULT_LATCH_HOLD_S,
) -> list[tuple[float, int]]:
    """Timed GPIO words that make an array wired as ``pin_map`` latch beam b at time t.

    Each event ``(t, b)`` becomes the data word (strobe low) at ``t - setup_s`` and the strobe
    edge at ``t``; the next event's data word lowers the strobe, so it must come at least
    ``hold_s`` after the previous edge, and a final word lowers the strobe ``hold_s`` after the
    last edge. Ascending in time; the one definition of the strobe protocol, used both by
    :meth:`PhasedArray.schedule_beams` and by the SSB sweep schedule.
    """
    if not isinstance(tx, bool):
        raise TypeError(f"tx must be True or False, got {tx!r}")
    setup, hold = positive("setup_s", setup_s, "s"), positive("hold_s", hold_s, "s")
    words: list[tuple[float, int]] = []
    previous_edge_s = -math.inf
    last = None
    for k, event in enumerate(events):
        try:
            t_raw, beam = event
            t = float(t_raw)
        except (TypeError, ValueError):
            raise TypeError(f"event {k} must be (time_s, beam), got {event!r}") from None
        if not math.isfinite(t):
            raise ValueError(f"event {k}: time {t_raw!r} s must be finite")
        if t - setup < previous_edge_s + hold:
            raise ValueError(
                f"event {k} at {t:.9g} s: its data word would change the pins "
                f"{setup:g} s before the edge, less than hold_s={hold:g} s after the "
                f"previous edge at {previous_edge_s:.9g} s"
            )
        low = pin_map.word(beam, tx=tx, latch=False)
        words += [(t - setup, low), (t, pin_map.word(beam, tx=tx, latch=True))]
        previous_edge_s, last = t, low
    if last is not None:
        words.append((previous_edge_s + hold, last))
    return words


# =========================================================================== the driver


class ChipInfo(NamedTuple):
    chip_id: int
    revision: int


class PhasedArray(Instrument):
    """An mmPSA-1808-class phased array: beam table over SPI, beam switching over USRP GPIO.

    ``bridge`` is the pyftdi URL of the USB-SPI bridge (``ftdi://ftdi:232h:SERIAL/1``);
    ``pin_map`` is ``(beam_bits, tx_rx, latch)`` or the config's ``GpioPinMap``;
    ``backend`` (a ``usb.backend.IBackend``) finds the bridge on another pyusb backend, e.g.
    ``sims.ftdi_usb_sim.FtdiUsbBackend`` in a dry run; ``link`` replaces the SPI link
    altogether. Opening checks that a beamformer answers with the expected chip ID.

    The codebook's phase codes are written as they are when it has 6-bit phase shifters and
    scaled by ``2**(6 - phase_bits)`` (the same phase) when it has fewer bits. The safe state
    (:meth:`close`, exceptions in a ``with`` block) is receive mode with the strobe ignored.
    """

    def __init__(
        self,
        bridge: str,
        *,
        codebook: DftCodebook,
        pin_map: Any,
        name: str | None = None,
        spi_frequency_hz: float = DEFAULT_SPI_FREQUENCY_HZ,
        backend: IBackend | None = None,
        link: SpiLink | None = None,
        expected_chip_id: int = CHIP_ID_MMPSA1808,
    ):
        if not isinstance(bridge, str) or not bridge:
            raise TypeError(f"bridge must be a pyftdi URL string, got {bridge!r}")
        if not isinstance(codebook, DftCodebook):
            raise TypeError(f"codebook must be a DftCodebook, got {type(codebook).__name__}")
        if codebook.n_elements > BEAM_TABLE_ELEMENTS:
            raise ValueError(
                f"codebook has {codebook.n_elements} elements; the array has {BEAM_TABLE_ELEMENTS}"
            )
        if codebook.n_beams > BEAM_TABLE_BEAMS:
            raise ValueError(
                f"codebook has {codebook.n_beams} beams; the beam table holds {BEAM_TABLE_BEAMS}"
            )
        if codebook.phase_bits > PHASE_CODE_BITS:
            raise ValueError(
                f"codebook uses {codebook.phase_bits}-bit phases; "
                f"the shifters have {PHASE_CODE_BITS} bits"
            )
        self.pin_map = BeamPinMap.coerce(pin_map)
        if self.pin_map.max_beams < codebook.n_beams:
            raise ValueError(
                f"{len(self.pin_map.beam_bits)} beam pins cannot address {codebook.n_beams} beams"
            )
        self.codebook = codebook
        self.bridge = bridge
        if link is None:
            link = PyftdiSpiLink(bridge, frequency_hz=spi_frequency_hz, backend=backend)
        elif not isinstance(link, SpiLink):
            raise TypeError(
                f"link must implement SpiLink (exchange, close), got {type(link).__name__}"
            )
        super().__init__(name=name or bridge, resource=link.resource)
        self.link: SpiLink = link
        try:
            self._check_chip(expected_chip_id)
        except BaseException:
            self._abandon()
            link.close()
            raise

    # -- register access ------------------------------------------------------------------

    def _exchange(self, out: bytes, readlen: int, command: str) -> bytes:
        self._check_open(command)
        log.debug("%s << %s", self.name, command)
        try:
            reply = self.link.exchange(out, readlen)
        except InstrumentError as exc:  # re-issue under this instrument's name and command
            exc.instrument, exc.command = self.name, command
            exc.args = (exc._render(),)
            raise
        if readlen:
            log.debug("%s >> %s", self.name, reply.hex())
        return reply

    def read_block(self, address: int, n_bytes: int) -> bytes:
        """``n_bytes`` consecutive register bytes from ``address`` (one streaming read)."""
        if not 0 < int(n_bytes) <= 0xFF00:
            raise ValueError(f"n_bytes must be 1..65280, got {n_bytes!r}")
        return self._exchange(
            spi_read_instruction(address), int(n_bytes), f"read 0x{int(address):03X} x{n_bytes}"
        )

    def write_block(self, address: int, data: bytes) -> None:
        """Write consecutive register bytes from ``address`` (one streaming write)."""
        if not data:
            raise ValueError("write_block needs at least one data byte")
        self._exchange(
            spi_write_frame(address, data), 0, f"write 0x{int(address):03X} {bytes(data).hex()}"
        )

    def _register(self, register: str | Register) -> Register:
        if isinstance(register, Register):
            return register
        try:
            return REGISTERS[register]
        except KeyError:
            raise KeyError(f"no register {register!r} in the mmsense beamformer map") from None

    def read_register(self, register: str | Register) -> int:
        """A whole register's value (multi-byte registers big-endian)."""
        reg = self._register(register)
        return int.from_bytes(self.read_block(reg.address, reg.n_bytes), "big")

    def write_register(self, register: str | Register, value: int) -> None:
        """Write a whole register; read-only registers raise ValueError before anything is sent."""
        reg = self._register(register)
        if reg.access != "rw":
            raise ValueError(f"register {reg.name} is read-only ({reg.access})")
        v = int(value)
        if not 0 <= v < (1 << reg.width_bits):
            raise ValueError(f"{reg.name}: {value!r} does not fit in {reg.width_bits} bits")
        self.write_block(reg.address, reg.to_bytes(v))

    def update_fields(self, register: str | Register, **fields: int) -> int:
        """Read-modify-write named fields of a register; returns the value written."""
        reg = self._register(register)
        value = reg.encode(self.read_register(reg), **fields)
        self.write_register(reg, value)
        return value

    # -- identity, health -----------------------------------------------------------------

    def chip_info(self) -> ChipInfo:
        """Chip ID and revision, read from the (read-only) ID registers."""
        return ChipInfo(self.read_register("CHIP_ID"), self.read_register("CHIP_REVISION"))

    def _check_chip(self, expected: int) -> None:
        info = self.chip_info()
        if info.chip_id in (0x0000, 0xFFFF):
            raise InstrumentDisconnected(
                f"no beamformer answers on the SPI bus of {self.bridge} "
                f"(chip ID reads 0x{info.chip_id:04X}: MISO not driven)",
                instrument=self.name,
                command="read CHIP_ID",
            )
        if info.chip_id != expected:
            raise BadReply(
                f"chip ID 0x{info.chip_id:04X} is not the expected 0x{expected:04X}; "
                "this driver speaks the mmsense mmPSA-1808-class map (REGISTER_MAP)",
                instrument=self.name,
                command="read CHIP_ID",
                reply=f"0x{info.chip_id:04X}",
            )

    def identify(self) -> str:
        """Identity string: chip ID and revision of the beamformer behind the bridge."""
        info = self.chip_info()
        return (
            f"mmPSA-1808-class beamformer, chip ID 0x{info.chip_id:04X}, "
            f"revision {info.revision}, on {self.bridge}"
        )

    def link_test(self, patterns: Iterable[int] = (0x55, 0xAA, 0x00, 0xFF)) -> None:
        """Write and read back the SCRATCH register; BadReply names the first bad pattern."""
        for p in patterns:
            self.write_register("SCRATCH", p)
            got = self.read_register("SCRATCH")
            if got != p:
                raise BadReply(
                    f"SCRATCH read back 0x{got:02X} after writing 0x{p:02X}: "
                    "the SPI link corrupts data",
                    instrument=self.name,
                    command=f"write/read SCRATCH 0x{p:02X}",
                    reply=f"0x{got:02X}",
                )

    def temperature_c(self) -> float:
        """Die temperature in deg C (TEMPERATURE code, T = -40 C + 0.5 C * code)."""
        return temperature_code_to_c(self.read_register("TEMPERATURE"))

    def status(self) -> dict[str, bool]:
        """STATUS flags by field name (PLL_LOCK, OVERTEMP, SPI error flags); reading clears
        the sticky error flags."""
        reg = REGISTERS["STATUS"]
        return {k: bool(v) for k, v in reg.decode(self.read_register(reg)).items()}

    def reset(self) -> None:
        """Soft reset: every register back to its power-on value (the beam table is cleared)."""
        self.write_register("INTERFACE_CONFIG", REGISTERS["INTERFACE_CONFIG"].encode(SOFT_RESET=1))

    # -- beam table -----------------------------------------------------------------------

    def _check_beam(self, beam: int) -> int:
        if isinstance(beam, bool) or not isinstance(beam, numbers.Integral):
            raise TypeError(f"beam must be an integer, got {beam!r}")
        if not 0 <= beam < self.codebook.n_beams:
            raise ValueError(
                f"beam {beam} outside the codebook's beams 0..{self.codebook.n_beams - 1}"
            )
        return int(beam)

    def beam_register_values(self, beam: int) -> np.ndarray:
        """The 8 beam-table bytes (EN << 7 | PHASE) that hold codebook beam ``beam``."""
        b = self._check_beam(beam)
        scale = 1 << (PHASE_CODE_BITS - self.codebook.phase_bits)
        values = np.zeros(BEAM_TABLE_ELEMENTS, dtype=np.int64)
        n = self.codebook.n_elements
        codes = np.asarray(self.codebook.phase_codes(b), dtype=np.int64) * scale
        enabled = np.asarray(self.codebook.enabled_mask(), dtype=bool)
        values[:n] = (enabled.astype(np.int64) << 7) | (codes & ((1 << PHASE_CODE_BITS) - 1))
        return values

    def _table_image(self) -> dict[int, int]:
        """{address: byte} of every beam-table register the codebook defines."""
        image: dict[int, int] = {}
        for b in range(self.codebook.n_beams):
            for n, v in enumerate(self.beam_register_values(b)):
                image[beam_element_register(b, n).address] = int(v)
        return image

    def load_codebook(self) -> None:
        """Write every codebook beam (phase codes and element enables) into the beam table."""
        for start, data in _contiguous_runs(self._table_image()):
            self.write_block(start, data)

    def verify_codebook(self) -> None:
        """Read the beam table back; VerificationError lists every register that differs."""
        image = self._table_image()
        mismatches: list[RegisterMismatch] = []
        for start, expected in _contiguous_runs(image):
            got = self.read_block(start, len(expected))
            differ = np.frombuffer(got, np.uint8) != np.frombuffer(expected, np.uint8)
            for i in (int(k) for k in np.flatnonzero(differ)):
                address = start + i
                hit = register_at(address)
                name = hit[0].name if hit is not None else f"0x{address:03X}"
                mismatches.append(RegisterMismatch(name, address, expected[i], got[i]))
        if mismatches:
            shown = "; ".join(str(m) for m in mismatches[:8])
            more = f"; ... and {len(mismatches) - 8} more" if len(mismatches) > 8 else ""
            raise VerificationError(
                f"beam table read-back differs from the codebook in {len(mismatches)} "
                f"register(s): {shown}{more}",
                mismatches=mismatches,
                instrument=self.name,
                command="verify_codebook",
            )

    # -- mode and beam over SPI -----------------------------------------------------------

    def select_beam_spi(self, beam: int) -> None:
        """Apply stored beam ``beam`` now (a write to ACTIVE_BEAM latches it)."""
        b = self._check_beam(beam)
        self.write_register("ACTIVE_BEAM", REGISTERS["ACTIVE_BEAM"].encode(BEAM=b))

    def active_beam(self) -> int:
        """The beam the array applies (latched over SPI or by the GPIO strobe)."""
        return REGISTERS["ACTIVE_BEAM"].field("BEAM").extract(self.read_register("ACTIVE_BEAM"))

    def set_mode(self, tx: bool) -> None:
        """Transmit (True) or receive (False) mode, over SPI (CONTROL.TX_EN)."""
        if not isinstance(tx, bool):
            raise TypeError(f"tx must be True or False, got {tx!r}")
        self.update_fields("CONTROL", TX_EN=int(tx))

    def is_transmitting(self) -> bool:
        """True when the array is in transmit mode (CONTROL.TX_EN)."""
        return bool(REGISTERS["CONTROL"].field("TX_EN").extract(self.read_register("CONTROL")))

    def set_latch_source(self, source: str) -> None:
        """``"gpio"``: the strobe's rising edge latches the GPIO beam index and TX/RX pin;
        ``"spi"``: the strobe is ignored (beams change only through ACTIVE_BEAM)."""
        if source not in ("spi", "gpio"):
            raise ValueError(f"latch source must be 'spi' or 'gpio', got {source!r}")
        self.update_fields("CONTROL", LATCH_SRC=int(source == "gpio"))

    # -- real-time path: USRP GPIO --------------------------------------------------------

    def gpio_mask(self) -> int:
        """The GPIO pins this array uses (beam bits, TX/RX, strobe) as a bit mask."""
        return self.pin_map.mask

    def gpio_word(self, beam: int, *, tx: bool, latch: bool) -> int:
        """The GPIO word carrying ``beam``, the TX/RX level and the strobe level."""
        return self.pin_map.word(self._check_beam(beam), tx=tx, latch=latch)

    def beam_words(self, beam: int, tx: bool) -> list[int]:
        """The two words a timed sequence writes: the data with the strobe low, then the same
        data with the strobe high (the rising edge latches the beam)."""
        return [self.gpio_word(beam, tx=tx, latch=False), self.gpio_word(beam, tx=tx, latch=True)]

    def schedule_beams(
        self,
        usrp: Any,
        events: Sequence[tuple[float, int]],
        *,
        tx: bool,
        setup_s: float = DEFAULT_LATCH_SETUP_S,
        hold_s: float = DEFAULT_LATCH_HOLD_S,
    ) -> list[tuple[float, int]]:
        """Queue timed GPIO writes so the array latches beam ``b`` at time ``t`` for each event.

        Each ``(t, b)`` becomes the data word (strobe low) at ``t - setup_s`` and the strobe
        edge at ``t``; the next event's data word lowers the strobe, so it must come at least
        ``hold_s`` after the previous edge, and a final word lowers the strobe ``hold_s``
        after the last edge. Times are on the USRP's clock (seconds). The array is set to
        latch on the strobe (CONTROL.LATCH_SRC) first, over SPI. Calls
        ``usrp.schedule_gpio_words(words, mask)`` and returns the words.
        """
        words = strobe_sequence(events, self.pin_map, tx=tx, setup_s=setup_s, hold_s=hold_s)
        for _, beam in events:
            self._check_beam(beam)
        if any(t < 0 for t, _ in words):
            raise ValueError(f"the first data word would be at {words[0][0]:.9g} s, before 0")
        if not words:
            return []
        self.set_latch_source("gpio")
        usrp.schedule_gpio_words(words, self.gpio_mask())
        return words

    # -- lifecycle ------------------------------------------------------------------------

    def _release(self) -> None:
        self.link.close()

    def settings(self) -> dict[str, Any]:
        """The beam codebook and pin map the array was opened with."""
        cb = self.codebook
        return {
            "n_elements": cb.n_elements,
            "n_beams": cb.n_beams,
            "phase_bits": cb.phase_bits,
            "beam_bits": list(self.pin_map.beam_bits),
        }

    def _make_safe(self) -> None:
        """Receive mode, strobe ignored (so no GPIO activity can switch it to transmit)."""
        try:
            self.write_register("CONTROL", 0)
        except InstrumentError as exc:
            log.warning("%s: could not put the array in receive mode: %s", self.name, exc)

    def __enter__(self) -> PhasedArray:
        return self
