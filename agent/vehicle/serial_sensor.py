"""A gas sensor on the companion computer's serial port, read by the agent itself
(``sensor.source: serial:///dev/ttyUSB0:9600``).

Line protocol (the same as `contrib/ardupilot/gas_sensor.lua`): ASCII, one reading per line,
the value in sensor units as a decimal number (optional sign, fraction, exponent) with
optional spaces around it, ending in LF (CR LF accepted): ``431.7\\r\\n``. Empty lines are
ignored. Anything else (text, binary noise, NaN/inf, a line over `MAX_LINE` bytes) is a
garbled reading: it is passed on as NaN, so the mission counts it as a bad reading
(`not_finite`), as it does a NaN NAMED_VALUE_FLOAT.

Time: each reading is stamped when its line ends with the vehicle's clock (the latest
``time_boot_ms / 1000`` the link has seen, the time base of every NAMED_VALUE_FLOAT reading;
telemetry comes at 5-10 Hz, so within ~0.2 s), never the computer's clock.

A small thread reads the port (pyserial, blocking reads with a timeout) and hands readings
to the event loop through a bounded buffer (`buffer_len`, oldest dropped and counted if the
mission stopped draining). A sensor that goes silent, garbles or is unplugged (the port
raises) makes no valid reading: the mission's sensor check then reports it stale and dead,
as for a MAVLink sensor; the thread keeps trying to reopen an unplugged port every
`reopen_s` (a USB sensor plugged back in under the same name is read again).
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from agent.vehicle.link import GasReading, LinkError, VehicleState

log = logging.getLogger(__name__)

MAX_LINE = 32  # bytes; a longer line is garbage
_NUMBER = re.compile(rb"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$")
SERIAL_URL_HELP = ("expected 'mavlink' or serial://DEVICE:BAUD, e.g. "
                   "serial:///dev/ttyUSB0:9600")


def parse_source(url: str) -> tuple[str, int] | None:
    """`sensor.source` -> (device path, baud) for a serial sensor, None for 'mavlink'.
    Raises ValueError (the problem, then `SERIAL_URL_HELP`) for anything else."""
    if url == "mavlink":
        return None
    if not isinstance(url, str) or not url.startswith("serial://"):
        raise ValueError(f"got {url!r}; {SERIAL_URL_HELP}")
    device, sep, baud = url[len("serial://"):].rpartition(":")
    if not sep or not device.startswith("/"):
        raise ValueError(f"got {url!r}: give the device's absolute path and the baud rate; "
                         f"{SERIAL_URL_HELP}")
    if not baud.isdigit() or not 50 <= int(baud) <= 4_000_000:
        raise ValueError(f"got {url!r}: baud {baud!r} is not a rate in 50..4000000; "
                         f"{SERIAL_URL_HELP}")
    return device, int(baud)


def parse_line(raw: bytes) -> float | None:
    """One line (without its LF) -> the reading; NaN if garbled; None if empty."""
    if raw.endswith(b"\r"):
        raw = raw[:-1]
    if not raw.strip():
        return None
    if len(raw) > MAX_LINE or not _NUMBER.match(raw):
        return math.nan
    v = float(raw)
    return v if math.isfinite(v) else math.nan


class LineSplitter:
    """Bytes in, complete lines out; a line over `MAX_LINE` bytes is kept only as a marker
    (so the buffer stays bounded) and parses as garbage."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._long = False

    def feed(self, data: bytes) -> list[bytes]:
        *lines, tail = data.split(b"\n")
        out = [self._take(chunk) for chunk in lines]
        self._add(tail)
        return out

    def _take(self, chunk: bytes) -> bytes:
        self._add(chunk)
        line = b"#" * (MAX_LINE + 1) if self._long else bytes(self._buf)
        self._buf.clear()
        self._long = False
        return line

    def _add(self, chunk: bytes) -> None:
        if self._long:
            return
        self._buf += chunk
        if len(self._buf) > MAX_LINE + 1:
            self._buf.clear()
            self._long = True


@dataclass
class SerialStats:
    lines: int = 0  # complete non-empty lines read
    garbled: int = 0  # of which garbage (passed on as NaN)
    unstamped: int = 0  # read before the vehicle clock was known: dropped
    dropped: int = 0  # the buffer was full: the oldest dropped
    opens: int = 0
    errors: int = 0  # the port failed (unplugged, I/O error)
    last_error: str | None = None


class SerialGasSensor:
    """Reads `device` at `baud` in a thread; `drain()` returns the readings since the last
    call. clock(): the vehicle time (s) now, or None if not known yet. name: the reading's
    name (the config's sensor.name, so the sensor check takes it)."""

    def __init__(self, device: str, baud: int, name: str,
                 clock: Callable[[], float | None], *, buffer_len: int = 20_000,
                 read_timeout_s: float = 0.2, reopen_s: float = 1.0,
                 opener: Callable[..., Any] | None = None) -> None:
        self.device, self.baud, self.name = device, int(baud), name
        self.clock = clock
        self.read_timeout_s, self.reopen_s = read_timeout_s, reopen_s
        self.source = f"serial:{device}"
        self.stats = SerialStats()
        self._opener = opener
        self._buf: deque[GasReading] = deque(maxlen=buffer_len)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: Any = None

    def _open(self) -> Any:
        if self._opener is not None:
            return self._opener(self.device, self.baud, timeout=self.read_timeout_s)
        import serial  # pyserial

        return serial.Serial(self.device, self.baud, timeout=self.read_timeout_s)

    def start(self) -> None:
        """Open the port (LinkError naming sensor.source if it cannot) and start reading."""
        try:
            self._port = self._open()
        except (OSError, ValueError) as e:  # serial.SerialException is an OSError
            raise LinkError(f"sensor.source serial://{self.device}:{self.baud}: cannot open "
                            f"{self.device} ({e}); check the sensor is plugged in and the "
                            "device name") from None
        self.stats.opens += 1
        self._thread = threading.Thread(target=self._run, name="serial-gas", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and close the port. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        self._close_port()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - closing a broken port
                pass

    def drain(self) -> list[GasReading]:
        with self._lock:
            out = list(self._buf)
            self._buf.clear()
        return out

    def wait_lines(self, n: int, timeout_s: float) -> bool:
        """Block until `n` lines in all have been read (or the port failed); for a caller
        that paces the sensor itself (tests, lockstep simulations). True if reached."""
        return self.wait(lambda st: st.lines >= n or self._port is None, timeout_s)

    def wait(self, pred: Callable[[SerialStats], bool], timeout_s: float) -> bool:
        """Block until pred(stats) holds (checked at every line and failure)."""
        with self._cond:
            return self._cond.wait_for(lambda: pred(self.stats), timeout_s)

    def _run(self) -> None:
        split = LineSplitter()
        while not self._stop.is_set():
            port = self._port
            if port is None:
                if self._stop.wait(self.reopen_s):
                    break
                try:
                    self._port = self._open()
                    self.stats.opens += 1
                    split = LineSplitter()
                    log.warning("gas sensor %s open again", self.device)
                except (OSError, ValueError):
                    pass
                continue
            try:
                data = port.read(max(1, port.in_waiting))
            except Exception as e:  # noqa: BLE001 - unplugged: SerialException, OSError
                self._fail(e)
                continue
            if data:
                for line in split.feed(bytes(data)):
                    self._line(line)

    def _fail(self, e: BaseException) -> None:
        with self._cond:
            self.stats.errors += 1
            self.stats.last_error = f"{type(e).__name__}: {e}"
            self._cond.notify_all()
        log.warning("gas sensor %s failed (%s); reopening every %.0f s", self.device, e,
                    self.reopen_s)
        self._close_port()

    def _line(self, raw: bytes) -> None:
        value = parse_line(raw)
        if value is None:
            return
        t = self.clock()
        with self._cond:
            self.stats.lines += 1
            self.stats.garbled += math.isnan(value)
            if t is None:
                self.stats.unstamped += 1
            else:
                if len(self._buf) == self._buf.maxlen:
                    self.stats.dropped += 1
                self._buf.append(GasReading(float(t), self.name, value, self.source))
            self._cond.notify_all()


class SerialGasLink:
    """A `VehicleLink` whose gas readings come from a serial sensor instead of
    NAMED_VALUE_FLOAT; everything else is the wrapped link's. The sensor is opened once the
    vehicle is connected (its readings need the vehicle clock)."""

    def __init__(self, link: Any, device: str, baud: int, name: str, **kw: Any) -> None:
        self.link = link
        self.sensor = SerialGasSensor(device, baud, name, self._clock, **kw)

    def _clock(self) -> float | None:
        st: VehicleState = self.link.state()
        return st.time_s

    async def connect(self, timeout_s: float) -> None:
        await self.link.connect(timeout_s)
        try:
            self.sensor.start()
        except LinkError:
            await self.link.close()
            raise

    def drain_gas(self) -> list[GasReading]:
        self.link.drain_gas()  # NAMED_VALUE_FLOATs of the same name are not this sensor's
        return self.sensor.drain()

    async def close(self) -> None:
        self.sensor.stop()
        await self.link.close()

    def __getattr__(self, name: str) -> Any:  # state, drain_attitude, arm, goto, ...
        return getattr(self.link, name)
