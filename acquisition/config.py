"""Campaign configuration: the pydantic models behind ``configs/*.yaml``.

A config is one YAML document. Its ``kind`` selects the measurement system:

* ``monostatic``: the mapping system of the monostatic paper (NI VST at a 3.5 GHz IF, two
  Keysight MXG LOs, two horns on rotators 0.6 m apart, NR uplink OFDM radar waveform), swept
  over scan directions at a list of cart locations.
* ``bistatic_ssb``: the angle-SLAM system (one USRP per node at a 2.8 GHz IF, 8-element
  phased arrays switched through GPIO per SSB, 64-SSB exhaustive beam-pair sweeps) along UE
  trajectories, at several array orientation pairs per point.

Unknown keys are errors, every value is range-checked, and cross-field rules (FFT size above
the active subcarriers, a configured power ceiling within the hardware's, a scan step that
divides the sector) are checked here, so that ``run_campaign.py check`` can refuse a bad
config before anything is switched on. Defaults are the papers' values
(``shared/PARAMETERS.md``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal
from urllib.parse import urlsplit

from pydantic import (
    AfterValidator,
    Discriminator,
    Field,
    PositiveFloat,
    PositiveInt,
    Tag,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from instruments.catalog import DRIVERS, drivers_of_kind
from instruments.validation import (
    ConfigError,
    Problem,
    StrictModel,
    read_yaml,
    validate_model,
)

if TYPE_CHECKING:
    from acquisition.nr import UplinkRadarWaveform

# ----------------------------------------------------------------------------- limits
# Everything a config can make big is bounded, so that check, run and the simulators never
# meet a size they cannot hold; an error names the key that went over (issue 13). The limits
# are far beyond any campaign of the papers (231 captures of 0.26 ms; 40 SSB frames).

#: Names (campaign, UE tracks) start file stems of the run directory and the captures.
MAX_NAME_CHARS = 64
MAX_DESCRIPTION_CHARS = 4000
#: Instrument addresses, ports, device args and endpoints; file paths (Linux PATH_MAX).
MAX_ADDRESS_CHARS = 256
MAX_PATH_CHARS = 4096
MAX_LOCATIONS = 10_000
#: 0.1 deg steps over a full circle.
MAX_SCAN_DIRECTIONS = 3601
MAX_TRACK_POINTS = 10_000
MAX_UE_TRACKS = 100
MAX_ORIENTATION_PAIRS = 100
#: About a day of captures at one per second: more than any lab booking.
MAX_CAPTURES = 100_000
#: 256 MiB of ci16 per capture file (the papers': 0.5 MB and 4.9 MB); simulators and
#: processing hold a capture in memory.
MAX_SAMPLES_PER_CAPTURE = 2**26
#: I/Q rates the radios reach: PXIe-5840 1.25 GS/s (1 GHz bandwidth); X310 / USRP-RIO 200 MS/s.
SDR_MAX_SAMPLE_RATE_HZ = {"ni_vst": 1.25e9, "usrp": 200e6}
#: 10 TB for the whole campaign.
MAX_BYTES_ON_DISK = 10 * 10**12
#: NR's largest FFT is 4096; 16 times oversampled at most.
MAX_FFT_SIZE = 2**16
#: Ten 10 ms frames of 120 kHz symbols.
MAX_OFDM_SYMBOLS = 11_200
#: One second of 10 ms frames.
MAX_FRAMES_PER_CAPTURE = 100
#: Instrument timeouts, settle and relocation times: an hour at most.
MAX_WAIT_S = 3600.0
#: Coordinates of locations, tracks and the BS.
MAX_COORDINATE_M = 1e5
MAX_FAULT_INJECTIONS = 1000
#: Range and angle cells of a chart (per axis), and particles of BP-SLAM (the paper: 1e5).
MAX_CHART_CELLS_PER_AXIS = 10_000
MAX_CHART_CELLS = 2**22  # range x angle cells of one chart (the paper's: 391 x 221)
MAX_PARTICLES = 10_000_000
SPEED_OF_LIGHT_M_S = 299_792_458.0
#: A rotator slower than this needs an hour for a turn (wall-time estimates divide by it).
MIN_SLEW_DEG_S = 0.1
MAX_SLEW_DEG_S = 720.0
BYTES_PER_SAMPLE_CI16 = 4  # interleaved int16 I and Q ("ci16_le" in SigMF)

_STEM_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


def _stem(v: str) -> str:
    if not _STEM_RE.match(v):
        raise ValueError(
            "expected letters, digits, '-' or '_', starting with a letter or digit (it names files)"
        )
    return v


def _one_line(v: str) -> str:
    if v != v.strip() or any(c in v for c in "\t\r\n"):
        raise ValueError("expected one line of text without leading or trailing spaces")
    return v


Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME_CHARS), AfterValidator(_stem)]
Address = Annotated[
    str, Field(min_length=1, max_length=MAX_ADDRESS_CHARS), AfterValidator(_one_line)
]
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Point2 = tuple[Coordinate, Coordinate]
Finite = Annotated[float, Field(allow_inf_nan=False)]
#: Powers: below thermal noise in 1 Hz (-174 dBm) to 10 MW; anything outside is a typo.
Dbm = Annotated[float, Field(ge=-200.0, le=100.0)]
Angle = Annotated[float, Field(ge=-720.0, le=720.0, allow_inf_nan=False)]
Timeout = Annotated[float, Field(gt=0.0, le=MAX_WAIT_S)]
Wait = Annotated[float, Field(ge=0.0, le=MAX_WAIT_S)]
Seed = Annotated[int, Field(ge=0, le=2**63 - 1)]


def _check_visa_resource(v: str) -> str:
    from pyvisa import rname

    try:
        parsed = rname.parse_resource_name(v)
    except rname.InvalidResourceName as exc:
        raise ValueError(
            "not a VISA resource string; expected e.g. 'TCPIP::192.168.10.21::5025::SOCKET', "
            f"'TCPIP::HOST::hislip0::INSTR' or 'GPIB0::19::INSTR' ({exc})"
        ) from None
    port = getattr(parsed, "port", None)
    if port is not None and not (str(port).isdigit() and 1 <= int(port) <= 65535):
        raise ValueError(f"port {port!r} is not a TCP port (1..65535)")
    host = getattr(parsed, "host_address", None)
    if host is not None and (not host or any(c.isspace() for c in host)):
        raise ValueError(f"host {host!r} is not a host name or address")
    return v


def _check_frequency_range(driver: str, v: float) -> float:
    info = DRIVERS.get(driver)
    if info and info.min_frequency_hz is not None and info.max_frequency_hz is not None:
        if not info.min_frequency_hz <= v <= info.max_frequency_hz:
            raise ValueError(
                f"outside the {info.name} range [{info.min_frequency_hz:g}, "
                f"{info.max_frequency_hz:g}] Hz"
            )
    return v


def _check_ftdi_url(v: str) -> str:
    """A pyftdi URL ``ftdi://VENDOR:PRODUCT[:SERIAL]/INTERFACE`` (pyftdi's URL scheme)."""
    parts = urlsplit(v)
    fields = parts.netloc.split(":")
    if (
        parts.scheme != "ftdi"
        or not 2 <= len(fields) <= 3
        or not all(fields[:2])
        or not re.fullmatch(r"/[1-4]", parts.path)
        or parts.query
        or parts.fragment
    ):
        raise ValueError(
            "expected a pyftdi URL like 'ftdi://ftdi:232h:SERIAL/1' (vendor:product[:serial], "
            "interface 1..4)"
        )
    return v


def _check_endpoint(v: str) -> str:
    scheme, sep, rest = v.partition("://")
    if scheme in ("ipc", "inproc") and sep and rest:
        return v
    host, colon, port = rest.rpartition(":")
    if (
        scheme != "tcp"
        or not sep
        or not colon
        or not host
        or any(c.isspace() for c in host)
        or not (port.isdigit() and 1 <= int(port) <= 65535)
    ):
        raise ValueError(
            "not a ZMQ endpoint; expected 'tcp://HOST:PORT' (e.g. 'tcp://192.168.40.1:5555'), "
            "'ipc://PATH' or 'inproc://NAME'"
        )
    return v


def _check_driver(name: str, kind: str) -> str:
    allowed = drivers_of_kind(kind)
    if name not in allowed:
        raise ValueError(f"driver must be one of {allowed} for this instrument")
    return name


def _check_protocol_range(low_deg: float, high_deg: float, info: ValidationInfo, hint: str) -> None:
    """Refuse rotator azimuths [low, high] that the configured driver's protocol cannot
    command; ``hint`` says how to fix the config."""
    span = PROTOCOL_AZIMUTH_RANGE_DEG.get(info.data.get("driver", ""))
    if span and not (span[0] <= low_deg and high_deg <= span[1]):
        raise ValueError(
            f"the {info.data['driver']} protocol can only command azimuths in "
            f"[{span[0]:g}, {span[1]:g}] deg; {hint}"
        )


def _check_power_ceiling(driver: str | None, max_power_dbm: float) -> float:
    info = DRIVERS.get(driver or "")
    hw = info.max_power_dbm if info else None
    if hw is not None and max_power_dbm > hw:
        raise ValueError(f"above the {driver} hardware limit of {hw:g} dBm")
    return max_power_dbm


def _check_below(power_dbm: float, max_power_dbm: float | None) -> float:
    if max_power_dbm is not None and power_dbm > max_power_dbm:
        raise ValueError(f"above max_power_dbm {max_power_dbm:g}")
    return power_dbm


# ----------------------------------------------------------------------------- instruments


class _RfSourceConfig(StrictModel):
    """The checks every RF source's section shares, on its fields as the section names them: the
    tuned frequency (``frequency_hz`` or ``if_hz``) and the power ceiling within the driver's
    hardware limits, and the set power (``power_dbm`` or ``tx_power_dbm``) below that ceiling."""

    @field_validator("frequency_hz", "if_hz", check_fields=False)
    @classmethod
    def _frequency_in_range(cls, v: float, info: ValidationInfo) -> float:
        return _check_frequency_range(info.data.get("driver", ""), v)

    @field_validator("max_power_dbm", check_fields=False)
    @classmethod
    def _ceiling(cls, v: float, info: ValidationInfo) -> float:
        return _check_power_ceiling(info.data.get("driver"), v)

    @field_validator("power_dbm", "tx_power_dbm", check_fields=False)
    @classmethod
    def _below_ceiling(cls, v: float, info: ValidationInfo) -> float:
        return _check_below(v, info.data.get("max_power_dbm"))


class SignalGeneratorConfig(_RfSourceConfig):
    """A Keysight MXG used as LO. ``max_power_dbm`` becomes the instrument's user power limit."""

    driver: str = "keysight_mxg"
    resource: Annotated[Address, AfterValidator(_check_visa_resource)] = Field(
        description="VISA resource string"
    )
    visa_library: Address = "@py"
    frequency_hz: PositiveFloat
    max_power_dbm: Dbm = Field(description="hard ceiling, set in the instrument before RF on")
    power_dbm: Dbm
    reference: Literal["internal", "external"] = "external"
    timeout_s: Timeout = 2.0

    @field_validator("driver")
    @classmethod
    def _driver(cls, v: str) -> str:
        return _check_driver(v, "signal_generator")


# Azimuth ranges the rotator protocols can express (GS-232B: "Maaa" takes 0..450 only).
PROTOCOL_AZIMUTH_RANGE_DEG = {"gs232b": (0.0, 450.0)}


class RotatorConfig(StrictModel):
    """A rotator/positioner under an antenna or array.

    ``mount_offset_deg`` is the rotator azimuth at which the antenna faces the cart's (or node's)
    0 deg direction: a pointing direction d (relative to the cart) is commanded as rotator
    azimuth d + mount_offset_deg. A GS-232B, whose protocol has no negative azimuths, is
    usually mounted with offset 180 so that a -50..50 deg scan becomes 130..230.
    """

    driver: str = "gs232b"
    port: Address = Field(description="device path or pyserial URL")
    baudrate: PositiveInt = 9600
    limits_deg: tuple[Angle, Angle] = (0.0, 360.0)
    mount_offset_deg: Angle = 0.0
    slew_deg_s: Annotated[float, Field(ge=MIN_SLEW_DEG_S, le=MAX_SLEW_DEG_S)] = Field(
        6.0,
        description="for wall-time estimates and the sim; a move waits this long on the lab's "
        "clock before its first arrival poll",
    )
    tolerance_deg: Annotated[float, Field(gt=0.0, le=45.0)] = 0.5
    settle_s: Wait = 0.2
    timeout_s: Timeout = 60.0

    @field_validator("baudrate")
    @classmethod
    def _baudrate(cls, v: int) -> int:
        from serial import SerialBase

        if v not in SerialBase.BAUDRATES:
            raise ValueError(
                f"not a standard serial baud rate; expected one of {list(SerialBase.BAUDRATES)}"
            )
        return v

    @field_validator("driver")
    @classmethod
    def _driver(cls, v: str) -> str:
        return _check_driver(v, "rotator")

    @field_validator("limits_deg")
    @classmethod
    def _ordered(cls, v: tuple[float, float], info: ValidationInfo) -> tuple[float, float]:
        if not v[0] < v[1]:
            raise ValueError("limits_deg must be [min, max] with min < max")
        _check_protocol_range(v[0], v[1], info, "use mount_offset_deg to shift the range")
        return v

    @field_validator("mount_offset_deg")
    @classmethod
    def _offset_in_protocol_range(cls, v: float, info: ValidationInfo) -> float:
        # the offset is a rotator azimuth (the antenna faces forward there): one the
        # protocol can command
        hint = f"give the equivalent offset in that range (e.g. {v % 360:g})"
        _check_protocol_range(v, v, info, hint)
        return v

    def azimuth_for(self, direction_deg: float) -> float:
        """Rotator azimuth that points the antenna at ``direction_deg`` (relative to the cart)."""
        return direction_deg + self.mount_offset_deg


class VstConfig(_RfSourceConfig):
    """The NI PXIe-5840 VST: RFSG transmits the waveform at the IF, RFSA captures it."""

    driver: Literal["ni_vst"] = "ni_vst"
    resource: Address = Field(description="NI-RFSA/RFSG resource name (NI MAX), e.g. PXI1Slot2")
    if_hz: PositiveFloat = 3.5e9
    max_power_dbm: Dbm = 10.0
    tx_power_dbm: Dbm = 0.0
    rx_reference_level_dbm: Dbm = -10.0
    timeout_s: Timeout = 10.0


class UsrpConfig(_RfSourceConfig):
    """One USRP (X310 / USRP-RIO 2974 class)."""

    driver: Literal["usrp"] = "usrp"
    args: Address = Field(description="UHD device args, e.g. 'type=x300,addr=...'")
    if_hz: PositiveFloat = 2.8e9
    clock_source: Literal["internal", "external", "gpsdo"] = "external"
    time_source: Literal["internal", "external", "gpsdo"] = "external"
    max_gain_db: Annotated[float, Field(gt=0.0, le=100.0)] = Field(
        31.5, description="the daughterboard's TX gain range"
    )
    power_at_max_gain_dbm: Dbm = Field(
        20.0, description="TX output power at full gain (calibration of the TX chain)"
    )
    max_power_dbm: Dbm = 10.0
    tx_gain_db: Annotated[float, Field(ge=0.0, le=40.0)] = 10.0
    rx_gain_db: Annotated[float, Field(ge=0.0, le=40.0)] = 20.0
    gpio_bank: Annotated[str, Field(pattern=r"^[A-Za-z0-9_]{1,16}$")] = "FP0"
    timeout_s: Timeout = 5.0

    @field_validator("args")
    @classmethod
    def _device_args(cls, v: str) -> str:
        if not all(re.fullmatch(r"[A-Za-z0-9_]+=[^,=\s]+", kv) for kv in v.split(",")):
            raise ValueError("expected UHD device args 'key=value,key=value' (uhd_find_devices)")
        return v

    @field_validator("tx_gain_db")
    @classmethod
    def _gain_within_power(cls, v: float, info: ValidationInfo) -> float:
        d = info.data
        if {"max_gain_db", "power_at_max_gain_dbm", "max_power_dbm"} <= d.keys():
            ceiling = d["max_gain_db"] - (d["power_at_max_gain_dbm"] - d["max_power_dbm"])
            if v > ceiling:
                raise ValueError(
                    f"would transmit above max_power_dbm {d['max_power_dbm']:g} "
                    f"(at most {ceiling:g} dB with this TX chain calibration)"
                )
        return v

    @property
    def max_tx_gain_db(self) -> float:
        """The TX gain at which the output reaches ``max_power_dbm``: the driver's hard cap."""
        return self.max_gain_db - (self.power_at_max_gain_dbm - self.max_power_dbm)


class GpioPinMap(StrictModel):
    """Which USRP front-panel GPIO pins drive the array's beam index, TX/RX select and latch."""

    beam_bits: list[Annotated[int, Field(ge=0, le=11)]] = Field(
        default_factory=lambda: [0, 1, 2], max_length=12
    )
    tx_rx: Annotated[int, Field(ge=0, le=11)] = 3
    latch: Annotated[int, Field(ge=0, le=11)] = 4

    @model_validator(mode="after")
    def _distinct(self) -> GpioPinMap:
        pins = [*self.beam_bits, self.tx_rx, self.latch]
        if len(set(pins)) != len(pins):
            raise ValueError(f"GPIO pins must be distinct, got {pins}")
        return self


class PhasedArrayConfig(StrictModel):
    """The 8-element phased array (mmPSA-1808 class) and its DFT codebook."""

    driver: str = "phased_array"
    bridge: Annotated[Address, AfterValidator(_check_ftdi_url)] = Field(
        "ftdi://ftdi:232h/1", description="pyftdi URL of the USB-SPI bridge"
    )
    n_elements: Annotated[int, Field(ge=1, le=1024)] = 8
    active: PositiveInt = 4
    phase_bits: Annotated[int, Field(ge=1, le=10)] = 6
    spacing_wl: Annotated[float, Field(gt=0.0, le=10.0)] = 0.588
    n_beams: PositiveInt = 8
    index_step: PositiveInt = 8
    gpio: GpioPinMap = Field(default_factory=GpioPinMap)

    @field_validator("driver")
    @classmethod
    def _driver(cls, v: str) -> str:
        return _check_driver(v, "phased_array")

    @model_validator(mode="after")
    def _codebook(self) -> PhasedArrayConfig:
        if self.active > self.n_elements:
            raise ValueError(f"active {self.active} exceeds n_elements {self.n_elements}")
        if self.n_beams * self.index_step > 2**self.phase_bits:
            raise ValueError(
                f"n_beams*index_step = {self.n_beams * self.index_step} exceeds the "
                f"{2**self.phase_bits} codebook indices of {self.phase_bits}-bit phase shifters"
            )
        if 2 ** len(self.gpio.beam_bits) < self.n_beams:
            raise ValueError(
                f"{len(self.gpio.beam_bits)} beam_bits cannot address {self.n_beams} beams"
            )
        return self


# ----------------------------------------------------------------------------- waveforms


class OfdmRadarWaveform(StrictModel):
    """NR uplink OFDM radar waveform of the monostatic paper [V-B]."""

    bandwidth_hz: PositiveFloat = 400e6
    scs_khz: Literal[15, 30, 60, 120] = 120
    n_active: PositiveInt = 3168
    fft_size: Annotated[int, Field(ge=1, le=MAX_FFT_SIZE)] = 4096
    n_symbols: Annotated[int, Field(ge=1, le=MAX_OFDM_SYMBOLS)] = 28
    modulation: Literal["qpsk", "16qam"] = "qpsk"
    seed: Seed = 0

    @field_validator("n_active")
    @classmethod
    def _occupied(cls, v: int, info: ValidationInfo) -> int:
        bw, scs = info.data.get("bandwidth_hz"), info.data.get("scs_khz")
        if bw is not None and scs is not None and v * scs * 1e3 > bw:
            raise ValueError(
                f"{v} subcarriers at {scs} kHz occupy {v * scs / 1e3:g} MHz, more than "
                f"bandwidth_hz {bw / 1e6:g} MHz"
            )
        return v

    @field_validator("fft_size")
    @classmethod
    def _fft(cls, v: int, info: ValidationInfo) -> int:
        if v & (v - 1):
            raise ValueError("fft_size must be a power of two")
        n_active = info.data.get("n_active")
        if n_active is not None and v <= n_active:
            raise ValueError(f"fft_size must exceed n_active ({n_active} subcarriers)")
        return v

    @property
    def sample_rate_hz(self) -> float:
        return self.fft_size * self.scs_khz * 1e3

    def build(self) -> UplinkRadarWaveform:
        """The waveform this section describes (the one the VST transmits, and the dry run's
        link budget reads)."""
        from acquisition.nr import UplinkRadarWaveform

        # every field but the occupied bandwidth, which only bounds n_active, is a parameter
        return UplinkRadarWaveform(**self.model_dump(exclude={"bandwidth_hz"}))


class SsbWaveform(StrictModel):
    """NR SSB bursts of the angle-SLAM paper [III-C]."""

    bandwidth_hz: PositiveFloat = 160e6
    scs_khz: Literal[15, 30, 60, 120] = 120
    fft_size: Annotated[int, Field(ge=1, le=MAX_FFT_SIZE)] = 1024
    n_id_cell: Annotated[int, Field(ge=0, le=1007)] = 0
    burst_pattern: Literal["paper", "case_d"] = "paper"
    guard_samples: Annotated[int, Field(ge=0, le=MAX_FFT_SIZE)] = Field(
        40,
        description="beam words take effect this many samples before each SSB's first CP; "
        "the array switches in < 300 ns [III-B], 37 samples at 122.88 MS/s",
    )
    on_short_gap: Literal["clip", "error"] = Field(
        "clip",
        description="where SSBs are back to back (case D) and the guard cannot be honoured: "
        "'clip' switches at the previous SSB's end (the transient falls in the next CP), "
        "'error' refuses the config",
    )
    frames_per_capture: Annotated[int, Field(ge=1, le=MAX_FRAMES_PER_CAPTURE)] = 1
    tx_power_dbm: Dbm = 0.0

    @field_validator("scs_khz")
    @classmethod
    def _ssb_fits(cls, v: int, info: ValidationInfo) -> int:
        bw = info.data.get("bandwidth_hz")
        if bw is not None and 240 * v * 1e3 > bw:
            raise ValueError(f"the SSB's 240 subcarriers do not fit in {bw / 1e6:g} MHz")
        return v

    @field_validator("fft_size")
    @classmethod
    def _fft(cls, v: int) -> int:
        if v & (v - 1):
            raise ValueError("fft_size must be a power of two")
        if v < 240:
            raise ValueError("fft_size is smaller than the SSB's 240 subcarriers")
        return v

    @property
    def sample_rate_hz(self) -> float:
        return self.fft_size * self.scs_khz * 1e3


# ----------------------------------------------------------------------------- plans


class LocationLine(StrictModel):
    """Evenly spaced cart locations along a line: ``start_m + i * step_m`` for i < count."""

    start_m: Point2
    step_m: Point2
    count: Annotated[int, Field(ge=1, le=MAX_LOCATIONS)]

    def points(self) -> list[Point2]:
        (x0, y0), (dx, dy) = self.start_m, self.step_m
        return [(x0 + i * dx, y0 + i * dy) for i in range(self.count)]


class ScanSector(StrictModel):
    """Scan directions relative to the cart heading, ``start_deg`` to ``stop_deg`` inclusive."""

    start_deg: Angle = -50.0
    stop_deg: Angle = 50.0
    step_deg: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 1.0

    @field_validator("stop_deg")
    @classmethod
    def _order(cls, v: float, info: ValidationInfo) -> float:
        start = info.data.get("start_deg")
        if start is not None and v < start:
            raise ValueError(f"must not be below start_deg {start:g}")
        return v

    @field_validator("step_deg")
    @classmethod
    def _divides(cls, v: float, info: ValidationInfo) -> float:
        start, stop = info.data.get("start_deg"), info.data.get("stop_deg")
        if start is not None and stop is not None:
            n = (stop - start) / v
            if n + 1 > MAX_SCAN_DIRECTIONS:
                raise ValueError(
                    f"gives {n + 1:.0f} scan directions over [{start:g}, {stop:g}] deg; "
                    f"expected at most {MAX_SCAN_DIRECTIONS}"
                )
            if abs(n - round(n)) > 1e-6:
                raise ValueError(f"does not divide the sector [{start:g}, {stop:g}] deg")
        return v

    def directions_deg(self) -> list[float]:
        n = round((self.stop_deg - self.start_deg) / self.step_deg) + 1
        return [self.start_deg + i * self.step_deg for i in range(n)]


def _locations_form(v: Any) -> str | None:
    # the tags are in brackets so that key paths leave them out (validation._clean_loc)
    if isinstance(v, dict | LocationLine):
        return "[line]"
    return "[points]" if isinstance(v, list | tuple) else None


class MonostaticPlan(StrictModel):
    """Where the cart goes and which directions the horns scan at each location."""

    locations: Annotated[
        Annotated[LocationLine, Tag("[line]")] | Annotated[list[Point2], Tag("[points]")],
        Discriminator(
            _locations_form,
            custom_error_type="locations_form",
            custom_error_message="expected a line {start_m, step_m, count} or a list of [x, y]",
        ),
    ] = Field(
        description="a line {start_m, step_m, count} or an explicit list of [x, y]",
        json_schema_extra={"maxItems": MAX_LOCATIONS},
    )
    heading_deg: Angle = Field(0.0, description="cart heading (the horns' 0 deg direction)")
    headings_deg: list[Angle] | None = Field(
        None,
        description="per-location headings (e.g. 0 then 180 on the way back)",
        max_length=MAX_LOCATIONS,
    )
    scan: ScanSector = ScanSector()
    relocation_s: Wait = Field(
        20.0, description="time a person needs to move the cart (wall-time estimate)"
    )

    def location_points(self) -> list[Point2]:
        if isinstance(self.locations, LocationLine):
            return self.locations.points()
        return list(self.locations)

    @model_validator(mode="after")
    def _headings(self) -> MonostaticPlan:
        n = len(self.location_points())
        if n == 0:
            raise ValueError("locations is empty")
        if n > MAX_LOCATIONS:
            raise ValueError(f"{n} locations; expected at most {MAX_LOCATIONS}")
        if self.headings_deg is not None and len(self.headings_deg) != n:
            raise ValueError(f"headings_deg has {len(self.headings_deg)} entries for {n} locations")
        return self

    def location_headings(self) -> list[float]:
        n = len(self.location_points())
        return list(self.headings_deg) if self.headings_deg else [self.heading_deg] * n


class OrientationPair(StrictModel):
    """Array orientations of UE and BS (PA) for one part of the sweep (Tables I/II).

    The angles are the paper's alpha: a beam whose dictionary angle (eq. 7, measured from the
    array axis) is theta points at global azimuth theta + alpha, so the array's broadside
    (theta = 90 deg) faces alpha + 90 deg.
    """

    ue_deg: Angle
    bs_deg: Angle
    points: (
        tuple[
            Annotated[int, Field(ge=1, le=MAX_TRACK_POINTS)],
            Annotated[int, Field(ge=1, le=MAX_TRACK_POINTS)],
        ]
        | None
    ) = Field(None, description="1-based [first, last] trajectory points this pair applies to")

    @property
    def ue_broadside_deg(self) -> float:
        return self.ue_deg + 90.0

    @property
    def bs_broadside_deg(self) -> float:
        return self.bs_deg + 90.0


class UeTrack(StrictModel):
    """One UE's trajectory: grid points visited in order (the paper's 0.8 m grid)."""

    name: Name
    points_m: list[Point2] = Field(min_length=2, max_length=MAX_TRACK_POINTS)


class BistaticPlan(StrictModel):
    """UE tracks, and the orientation pairs measured at every trajectory point."""

    bs_position_m: Point2
    ue_tracks: list[UeTrack] = Field(min_length=1, max_length=MAX_UE_TRACKS)
    orientations: list[OrientationPair] = Field(min_length=1, max_length=MAX_ORIENTATION_PAIRS)
    relocation_s: Wait = 10.0

    @model_validator(mode="after")
    def _names(self) -> BistaticPlan:
        names = [t.name for t in self.ue_tracks]
        if len(set(names)) != len(names):
            raise ValueError(f"ue_tracks names must be unique, got {names}")
        return self

    def orientations_at(self, point_index: int) -> list[OrientationPair]:
        """Orientation pairs that apply at 0-based trajectory point ``point_index``."""
        k = point_index + 1
        return [o for o in self.orientations if o.points is None or o.points[0] <= k <= o.points[1]]


# ----------------------------------------------------------------------------- processing


class MonostaticProcessing(StrictModel):
    """Range-angle charts, detection, maps and tracking [VI-A, VI-B]."""

    max_range_m: Annotated[float, Field(gt=0.0, le=MAX_COORDINATE_M)] = 30.0
    range_cells: Annotated[int, Field(ge=1, le=MAX_CHART_CELLS_PER_AXIS)] = 391
    angle_cells: Annotated[int, Field(ge=1, le=MAX_CHART_CELLS_PER_AXIS)] = 221
    ista_lambda_policy: Literal["noise", "relative"] = Field(
        "noise",
        description="lambda of eq. (14) from the measured noise (processing.detection."
        "noise_lambda) or ista_lambda times the smallest lambda that empties the chart",
    )
    ista_lambda: PositiveFloat = Field(
        0.08,
        description="ista_lambda_policy 'relative': lambda of eq. (14) relative to the smallest "
        "lambda that empties the chart (the paper's 0.08)",
    )
    ista_beta: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.5
    sparse_solver: Literal["fista", "ista"] = Field(
        "fista", description="fista reaches Algorithm 1's objective several times faster"
    )
    ista_max_iter: Annotated[int, Field(ge=1, le=100_000)] = 150
    ista_tol: PositiveFloat = 1e-3
    window: Literal["hamming", "hann", "rect"] = "hamming"
    min_separation_m: PositiveFloat = 2.3
    min_separation_deg: PositiveFloat = 20.0
    max_targets: Annotated[int, Field(ge=1, le=1000)] = 10
    dynamic_range_db: Annotated[float, Field(ge=-300.0, lt=0.0)] = -60.0
    min_range_m: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = Field(
        1.5,
        description="blind zone: no detection nearer than this (the TX-RX direct coupling's "
        "range main lobe ends 0.79 m out at 400 MHz, Hamming)",
    )
    grid_cell_m: Annotated[float, Field(ge=1e-3, le=100.0)] = 0.2
    # measurement selection, eqs. (18)-(19) [VI-B]
    measurement_selection: bool = Field(
        True, description="feed the tracker only measurements eq. (19) selects"
    )
    p_prior_h0: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.5
    p_th: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.01
    d_th_m: PositiveFloat = 2.3
    sigma_h0_db: PositiveFloat = 2.0
    sigma_h1_db: PositiveFloat = 10.0
    # IMM-EKF tracking and smoothing [IV-C, VI-B]
    cwnv_psd_m2_s: PositiveFloat = 1e-6
    cwna_psd_m2_s3: PositiveFloat = 0.05
    angle_std_deg: PositiveFloat = 10.0
    range_std_m: PositiveFloat = 0.2
    model_priors: tuple[
        Annotated[float, Field(ge=0.0, le=1.0)], Annotated[float, Field(ge=0.0, le=1.0)]
    ] = Field((0.85, 0.15), description="CV and CA model probabilities; they sum to 1")
    gate_probability: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.99
    confirmation_hits: Annotated[int, Field(ge=1, le=1000)] = Field(
        3, description="locations with a detection that confirm a track (processing.imm)"
    )
    max_missed_steps: Annotated[int, Field(ge=0, le=1000)] = Field(
        0,
        description="consecutive misses a track coasts through; deleted at the next one "
        "(the paper's 0: dropped at its first miss)",
    )
    follow_cart_motion: bool = Field(
        True,
        description="change every CWNA velocity with the cart's velocity as a specular "
        "point's changes (turns, stops, returns; processing.imm); false: the paper's "
        "constant-velocity model alone",
    )
    smoother_max_std_m: PositiveFloat | None = Field(
        None,
        description="absolute reliability threshold on the smoothed position std (m); None: "
        "kept when better pinned down than one detection (processing.imm_smoother)",
    )
    gospa_c_m: PositiveFloat = 1.0
    gospa_p: Annotated[float, Field(ge=1.0, le=10.0)] = 2.0

    @field_validator("model_priors")
    @classmethod
    def _priors_sum_to_one(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not math.isclose(sum(v), 1.0, abs_tol=1e-9):
            raise ValueError(f"model probabilities sum to {sum(v):g}; expected 1")
        return v


class BistaticProcessing(StrictModel):
    """RSRP, Angle-Extract and BP-SLAM parameters [IV, V-A1]."""

    n_particles: Annotated[int, Field(ge=1, le=MAX_PARTICLES)] = 100_000
    driving_noise_var: PositiveFloat = 0.0711
    p_detect: Annotated[float, Field(gt=0.0, le=1.0)] = 0.95
    p_survive: Annotated[float, Field(gt=0.0, le=1.0)] = 0.999
    mu_false: PositiveFloat = 0.1
    mu_new: PositiveFloat = 1e-6
    detection_threshold: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.5
    unreliability_threshold: Annotated[float, Field(gt=0.0, lt=1.0)] = 1e-4
    angle_std_deg: PositiveFloat = Field(
        6.0, description="BP-SLAM angle std for dictionary angles (the paper's grid error)"
    )
    angle_method: Literal["fit", "dictionary"] = Field(
        "fit",
        description="path angles: the beam-pattern fit with its own variance (sub-beam), or "
        "Algorithm 1's dictionary angle with angle_std_deg (the paper as written)",
    )
    heading_change_probability: Annotated[float, Field(ge=0.0, le=1.0)] = Field(
        0.5,
        description="share of UE particles that leave a track point in a new direction at "
        "the track's step (stop-and-go grid motion); 0: the paper's eq. (19) alone",
    )
    second_order_clutter: bool = Field(
        True,
        description="clutter intensity includes the double bounces the confirmed VAs predict "
        "(processing.slam); false: the paper's uniform clutter",
    )
    pa_always_exists: bool = Field(
        True,
        description="the PA (the BS) keeps existence 1 while its LOS is not detected; false: "
        "the paper's existence update, which can prune it",
    )
    use_imu: bool = False
    ospa_c_m: PositiveFloat = 5.0
    ospa_p: Annotated[float, Field(ge=1.0, le=10.0)] = 2.0
    seed: Seed = 0


# ----------------------------------------------------------------------------- campaign


class FaultPolicy(StrictModel):
    """What the runner does when an instrument faults."""

    max_retries: Annotated[int, Field(ge=0, le=20)] = 3
    on_exhausted: Literal["stop", "skip"] = "stop"


class FaultInjection(StrictModel):
    """Dry runs: make the simulator behind ``instrument`` fail ``count`` times, just before the
    plan's capture number ``at_capture`` (0-based), to exercise a recovery path.

    The phased arrays' faults (``no_device``, ``unpowered``, ``corrupt_readback``,
    ``stuck_bit``) are conditions of the hardware: they last for the rest of the run (``count``
    does not apply) and are found when the array is opened and its codebook written and read
    back. They are open-time faults: with ``at_capture: 0`` they are armed before the arrays
    are opened and the run stops with the array's typed error; other ``at_capture`` values are
    refused, and so is ``pll_unlock``, which no driver checks yet (``acquisition.dry_run``)."""

    instrument: Name = Field(description="instrument role, e.g. lo_tx, rotator_rx")
    fault: Name = Field(description="e.g. no_reply, scpi_error, stall, overflow")
    at_capture: Annotated[int, Field(ge=0, le=MAX_CAPTURES)] = 0
    count: Annotated[int, Field(ge=1, le=100)] = 1


class SimulationConfig(StrictModel):
    """Dry-run only: receiver noise, seed, and faults to inject."""

    noise_figure_db: Annotated[float, Field(ge=0.0, le=30.0)] = 8.0
    seed: Seed = 0
    max_reflection_order: Annotated[int, Field(ge=0, le=4)] = Field(
        2,
        description="specular bounces the image method traces (the paper's ray tracer: up to 6; "
        "higher orders put multi-bounce ghosts beyond the walls, V-C)",
    )
    inject_faults: list[FaultInjection] = Field(
        default_factory=list, max_length=MAX_FAULT_INJECTIONS
    )
    channel: Literal["image", "raytrace"] = Field(
        "image",
        description="channel backend of the simulated world: 'image' (2-D image method, fast) "
        "or 'raytrace' (3-D Sionna RT scene of the scenario, sims.raytrace)",
    )
    clock: Literal["virtual", "real"] = Field(
        "virtual",
        description="lab clock of the dry run (instruments.clock): 'virtual' (slews, settles and "
        "cart moves take their modelled time at once; ETA and manifest durations are lab time) "
        "or 'real' (every wait lasts as long as in the lab: a rehearsal in real time)",
    )


class MonostaticInstruments(StrictModel):
    vst: VstConfig
    lo_tx: SignalGeneratorConfig
    lo_rx: SignalGeneratorConfig
    rotator_tx: RotatorConfig
    rotator_rx: RotatorConfig


class BistaticInstruments(StrictModel):
    bs_usrp: UsrpConfig
    ue_usrp: UsrpConfig
    bs_array: PhasedArrayConfig = PhasedArrayConfig()
    ue_array: PhasedArrayConfig = PhasedArrayConfig()
    bs_rotator: RotatorConfig | None = None
    ue_rotator: RotatorConfig | None = None
    bs_agent: Annotated[Address, AfterValidator(_check_endpoint)] | None = Field(
        None, description="ZMQ endpoint of the BS node agent; None runs both halves locally"
    )

    @model_validator(mode="after")
    def _bridges_select_their_devices(self) -> BistaticInstruments:
        # two FT232H bridges: each URL must name its serial, or both open the first one found
        serials = {}
        for side in ("bs_array", "ue_array"):
            netloc = urlsplit(getattr(self, side).bridge).netloc.split(":")
            serials[side] = netloc[2] if len(netloc) == 3 else ""
        errors = [
            InitErrorDetails(
                type=PydanticCustomError(
                    "bridge_serial",
                    "names no serial; with two arrays each bridge URL must select its device, "
                    "like 'ftdi://ftdi:232h:BS0001/1'",
                ),
                loc=(side, "bridge"),
                input=getattr(self, side).bridge,
            )
            for side, serial in serials.items()
            if not serial
        ]
        if not errors and serials["bs_array"] == serials["ue_array"]:
            errors.append(
                InitErrorDetails(
                    type=PydanticCustomError(
                        "bridge_serial",
                        "selects the same device as bs_array.bridge; expected one bridge per array",
                    ),
                    loc=("ue_array", "bridge"),
                    input=self.ue_array.bridge,
                )
            )
        if errors:  # a ValidationError keeps each problem's key path
            raise ValidationError.from_exception_data(type(self).__name__, errors)
        return self


class CampaignBase(StrictModel):
    name: Name = Field(description="names the run directory: letters, digits, '-' and '_'")
    description: Annotated[str, Field(max_length=MAX_DESCRIPTION_CHARS)] = ""
    scenario: Annotated[
        str, Field(min_length=1, max_length=MAX_PATH_CHARS), AfterValidator(_one_line)
    ] = Field(description="scenario name or path, used in dry runs")
    carrier_hz: Annotated[float, Field(gt=0.0, le=300e9)] = 28e9
    faults: FaultPolicy = FaultPolicy()
    simulation: SimulationConfig = SimulationConfig()


class MonostaticCampaign(CampaignBase):
    """The mapping campaign of the monostatic paper."""

    kind: Literal["monostatic"]
    antenna_separation_m: Annotated[float, Field(gt=0.0, le=100.0)] = 0.6
    horn_gain_dbi: Annotated[float, Field(gt=0.0, le=60.0)] = 20.0
    horn_beamwidth_deg: Annotated[float, Field(gt=0.0, lt=180.0)] = 17.0
    instruments: MonostaticInstruments
    waveform: OfdmRadarWaveform = OfdmRadarWaveform()
    plan: MonostaticPlan
    processing: MonostaticProcessing = MonostaticProcessing()

    def cross_check(self) -> list[Problem]:
        """Rules that span sections: both LOs must convert the VST's IF to the carrier."""
        problems = []
        if_hz = self.instruments.vst.if_hz
        for role in ("lo_tx", "lo_rx"):
            lo = getattr(self.instruments, role).frequency_hz
            if not any(
                math.isclose(f, self.carrier_hz, rel_tol=1e-9) for f in (lo + if_hz, lo - if_hz)
            ):
                problems.append(
                    Problem(
                        f"instruments.{role}.frequency_hz",
                        f"with the VST IF {if_hz:g} Hz this LO does not reach carrier_hz "
                        f"{self.carrier_hz:g} (low-side LO would be {self.carrier_hz - if_hz:g})",
                        lo,
                        True,
                    )
                )
        w, p = self.waveform, self.processing
        # an OFDM radar's range is unambiguous up to c / (2 * subcarrier spacing)
        unambiguous_m = SPEED_OF_LIGHT_M_S / (2.0 * w.scs_khz * 1e3)
        if p.max_range_m > unambiguous_m:
            problems.append(
                Problem(
                    "processing.max_range_m",
                    f"beyond the unambiguous range c/(2*scs) = {unambiguous_m:.1f} m of "
                    f"{w.scs_khz} kHz subcarriers",
                    p.max_range_m,
                    True,
                )
            )
        if p.range_cells * p.angle_cells > MAX_CHART_CELLS:
            problems.append(
                Problem(
                    "processing.range_cells",
                    f"range_cells x angle_cells = {p.range_cells * p.angle_cells} chart cells; "
                    f"expected at most {MAX_CHART_CELLS}",
                )
            )
        if p.min_range_m >= p.max_range_m:
            problems.append(
                Problem(
                    "processing.min_range_m",
                    f"expected below max_range_m {p.max_range_m:g}",
                    p.min_range_m,
                    True,
                )
            )
        problems += _sample_rate_problems(w.sample_rate_hz, {"vst": self.instruments.vst.driver})
        from acquisition.nr.numerology import Numerology
        from acquisition.nr.ofdm import ofdm_symbol_layout

        cp, starts = ofdm_symbol_layout(Numerology(w.scs_khz, w.fft_size), w.n_symbols)
        samples = int(starts[-1] + cp[-1] + w.fft_size)
        captures = len(self.plan.location_points()) * len(self.plan.scan.directions_deg())
        return problems + size_problems(
            captures, samples, "plan (locations x scan directions)", "waveform.n_symbols"
        )


class BistaticCampaign(CampaignBase):
    """The angle-SLAM campaign of the bistatic paper."""

    kind: Literal["bistatic_ssb"]
    instruments: BistaticInstruments
    waveform: SsbWaveform = SsbWaveform()
    plan: BistaticPlan
    processing: BistaticProcessing = BistaticProcessing()

    def cross_check(self) -> list[Problem]:
        """Rules that span sections: orientation point ranges must be ordered."""
        problems = []
        for i, o in enumerate(self.plan.orientations):
            if o.points is not None and o.points[0] > o.points[1]:
                problems.append(
                    Problem(
                        f"plan.orientations[{i}].points",
                        "must be [first, last] with first <= last",
                        list(o.points),
                        True,
                    )
                )
        from acquisition.nr.numerology import Numerology

        w = self.waveform
        inst = self.instruments
        problems += _sample_rate_problems(
            w.sample_rate_hz, {"bs_usrp": inst.bs_usrp.driver, "ue_usrp": inst.ue_usrp.driver}
        )
        samples = w.frames_per_capture * Numerology(w.scs_khz, w.fft_size).samples_per_frame
        captures = 0
        for track in self.plan.ue_tracks:
            n = len(track.points_m)
            for o in self.plan.orientations:
                first, last = o.points if o.points is not None else (1, n)
                captures += max(0, min(last, n) - first + 1)
        return problems + size_problems(
            captures,
            samples,
            "plan (track points x orientation pairs)",
            "waveform.frames_per_capture",
        )


def _sample_rate_problems(rate_hz: float, radios: dict[str, str]) -> list[Problem]:
    """fft_size x scs is the I/Q rate each radio must run at."""
    problems = []
    for role, driver in radios.items():
        top = SDR_MAX_SAMPLE_RATE_HZ.get(driver)
        if top is not None and rate_hz > top:
            problems.append(
                Problem(
                    "waveform.fft_size",
                    f"fft_size x scs = {rate_hz / 1e6:g} MS/s, above the {top / 1e6:g} MS/s "
                    f"the {driver} of instruments.{role} can sample at",
                )
            )
            break
    return problems


def size_problems(
    captures: int, samples_per_capture: int, captures_key: str, samples_key: str
) -> list[Problem]:
    """The limits on what a campaign records: captures, samples per capture, bytes on disk."""
    problems = []
    if captures > MAX_CAPTURES:
        problems.append(
            Problem(captures_key, f"{captures} captures; expected at most {MAX_CAPTURES}")
        )
    if samples_per_capture > MAX_SAMPLES_PER_CAPTURE:
        problems.append(
            Problem(
                samples_key,
                f"{samples_per_capture} samples per capture; expected at most "
                f"{MAX_SAMPLES_PER_CAPTURE} ({MAX_SAMPLES_PER_CAPTURE * BYTES_PER_SAMPLE_CI16} "
                "bytes of ci16)",
            )
        )
    total = captures * samples_per_capture * BYTES_PER_SAMPLE_CI16
    if total > MAX_BYTES_ON_DISK:
        problems.append(
            Problem(
                captures_key,
                f"the campaign would write {total / 1e12:.3g} TB of ci16 samples; expected at "
                f"most {MAX_BYTES_ON_DISK / 1e12:g} TB",
            )
        )
    return problems


Campaign = MonostaticCampaign | BistaticCampaign
_MODELS: dict[str, type[MonostaticCampaign] | type[BistaticCampaign]] = {
    "monostatic": MonostaticCampaign,
    "bistatic_ssb": BistaticCampaign,
}


def parse_config(data: Any, source: str = "<config>") -> Campaign:
    """Validate a parsed config document; ``kind`` selects the model."""
    if not isinstance(data, dict):
        return validate_model(MonostaticCampaign, data, source)  # raises the mapping error
    kind = data.get("kind")
    if not isinstance(kind, str) or kind not in _MODELS:  # a list is not hashable
        raise ConfigError(
            source,
            [Problem("kind", f"must be one of {sorted(_MODELS)}", kind, "kind" in data)],
        )
    campaign = validate_model(_MODELS[kind], data, source)
    problems = campaign.cross_check()
    if problems:
        raise ConfigError(source, problems)
    return campaign


def load_config(path: str | Path) -> Campaign:
    """Load and validate a campaign config file."""
    return parse_config(read_yaml(path), str(path))


def json_schema() -> dict[str, Any]:
    """JSON Schema of campaign configs (both kinds, discriminated by ``kind``)."""
    adapter: TypeAdapter[Any] = TypeAdapter(Annotated[Campaign, Field(discriminator="kind")])
    schema = adapter.json_schema()
    schema["title"] = "mmsense campaign config"
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema
