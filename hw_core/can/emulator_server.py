"""Serve an `ArmEmulator` on a python-can bus: answer every frame, step the plant in real time.

- `EmulatorServer(bus, emulator)`: `serve(duration_s)` blocks (the CLI), `start()`/`stop()` run
  the same loop in a background thread (tests, the no-hardware arm_can).
- `attach(bus, emulator)`: a started server.
- `EmulatedBus`: an emulated OpenArm on a fresh python-can `virtual` channel of this process;
  open a `MotorBus` on its `bus_config` to talk to it.
- `InProcessArmBus`: an emulated arm wired straight into a python-can bus object, for the
  arm_can process: answers at once, no thread and no message copies, so a 500 Hz CAN loop
  of an emulated arm costs about what it costs with a real adapter.

With `bus.py`, the only module importing python-can.
"""

import logging
import signal
import threading
import time
import uuid
from collections import deque

import can

from hw_core.can.bus import BusConfig, open_can_bus
from hw_core.can.emulator import ArmEmulator
from hw_core.can.protocol import Frame

log = logging.getLogger(__name__)


class EmulatorServer:
    """Answers the frames arriving on `bus` with `emulator` and advances it at `step_hz`."""

    def __init__(
        self,
        bus: can.BusABC,
        emulator: ArmEmulator,
        *,
        step_hz: float = 1000.0,
        max_step_s: float = 0.01,
    ):
        self.bus = bus
        self.emulator = emulator
        self.step_period_s = 1.0 / step_hz
        # A starved thread advances at most this much per step: emulated time then runs slow
        # instead of the plant taking one long (inaccurate) step.
        self.max_step_s = max_step_s
        self.frames_received = 0
        self.replies_sent = 0
        self.send_errors = 0
        self.recv_errors = 0
        self.error: "BaseException | None" = None  # what ended a background thread, if anything
        self._stop = threading.Event()
        self._thread: "threading.Thread | None" = None

    def serve(self, duration_s: "float | None" = None) -> None:
        """Serve until stop() is called or `duration_s` (None: forever) has passed."""
        start = last_step = time.monotonic()
        end = float("inf") if duration_s is None else start + duration_s
        next_step = start + self.step_period_s
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            if now >= next_step:
                self.emulator.advance(min(now - last_step, self.max_step_s))
                last_step = now
                next_step += self.step_period_s
                if next_step <= now:  # fell behind: do not try to catch up in a burst
                    next_step = now + self.step_period_s
            msg = self._recv(min(next_step, end) - time.monotonic())
            if msg is not None:
                self._answer(msg)

    def _recv(self, timeout_s: float) -> "can.Message | None":
        try:
            return self.bus.recv(timeout=max(0.0, timeout_s))
        except can.CanError as exc:  # e.g. an undecodable datagram on udp_multicast
            self.recv_errors += 1
            log.warning("emulator receive failed: %s", exc)
            return None

    def _answer(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or len(msg.data) > 8:
            return
        self.frames_received += 1
        for reply in self.emulator.handle(Frame(msg.arbitration_id, bytes(msg.data))):
            out = can.Message(
                arbitration_id=reply.arbitration_id,
                data=reply.data,
                is_extended_id=False,
                is_fd=msg.is_fd,  # answer in the format the host uses
                bitrate_switch=msg.bitrate_switch,
            )
            try:
                self.bus.send(out)
                self.replies_sent += 1
            except can.CanError as exc:
                self.send_errors += 1
                log.warning("emulator send failed: %s", exc)

    # --- background thread -------------------------------------------------------------------
    def start(self) -> "EmulatorServer":
        if self._thread is not None:
            raise RuntimeError("server already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="can-emulator", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self.serve()
        except BaseException as exc:  # kept for the owner to see; the thread just ends
            self.error = exc
            log.exception("emulator server stopped by an error")

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the loop and wait (at most timeout_s) for the thread to end."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("emulator server thread did not stop within %.1f s", timeout_s)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> "EmulatorServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def attach(bus: can.BusABC, emulator: "ArmEmulator | None" = None, **kwargs) -> EmulatorServer:
    """Start serving `emulator` (default: an emulated OpenArm v10) on `bus` in a thread."""
    return EmulatorServer(bus, emulator if emulator is not None else ArmEmulator(), **kwargs).start()


class EmulatedBus:
    """An emulated OpenArm answering on its own python-can `virtual` channel of this process.

        with EmulatedBus() as emulated:
            with MotorBus(emulated.bus_config) as motors:
                motors.enable()
    """

    def __init__(self, emulator: "ArmEmulator | None" = None, channel: "str | None" = None, step_hz: float = 1000.0):
        self.emulator = emulator if emulator is not None else ArmEmulator()
        self.channel = channel or f"hw-emulated-arm-{uuid.uuid4().hex[:8]}"
        self.bus_config = BusConfig(interface="virtual", channel=self.channel)
        self.step_hz = step_hz
        self.server: "EmulatorServer | None" = None
        self._bus: "can.BusABC | None" = None

    def __enter__(self) -> "EmulatedBus":
        self._bus = open_can_bus(self.bus_config)
        self.server = attach(self._bus, self.emulator, step_hz=self.step_hz)
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.server is not None:
                self.server.stop()
        finally:
            if self._bus is not None:
                self._bus.shutdown()


def run_emulated_arm(
    bus_config: BusConfig,
    emulator: "ArmEmulator | None" = None,
    *,
    duration_s: "float | None" = None,
    step_hz: float = 1000.0,
    on_ready=None,
) -> EmulatorServer:
    """Open `bus_config` and serve an emulated arm on it in this thread until `duration_s` has
    passed, Ctrl-C or SIGTERM. `on_ready()` is called once the bus is open. Returns the server,
    for its counts.

    In the main thread the signals only ask the loop to stop (it looks at every step, ≤ 1 ms):
    an exception raised inside the bus library's receive could leave the bus half shut."""
    bus = open_can_bus(bus_config)
    server = EmulatorServer(bus, emulator if emulator is not None else ArmEmulator(), step_hz=step_hz)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, lambda *_: server.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        if on_ready is not None:
            on_ready()
        server.serve(duration_s)
    except KeyboardInterrupt:
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bus.shutdown()
    return server


class InProcessArmBus(can.BusABC):
    """A python-can bus whose other end is an `ArmEmulator`, in the sending thread.

    Every frame sent is answered at once (as real motors answer within ~0.1 ms), and before
    it is handled the plant advances by the real time since the previous frame (the motors
    hold their newest command in between). After a long pause (a stopped process) the arm
    advances at most `max_gap_s`, enough for the motors' command timeout to fire.
    """

    def __init__(self, emulator: ArmEmulator, max_gap_s: float = 0.25, min_step_s: float = 0.001,
                 **kwargs):
        super().__init__(channel="in-process-arm", **kwargs)
        self.channel_info = "in-process emulated arm"
        self.emulator = emulator
        self.max_gap_s = max_gap_s
        self.min_step_s = min_step_s  # the 8 frames of one cycle share one plant step
        self._replies: deque = deque()
        self._last = time.monotonic()

    def send(self, msg: can.Message, timeout: "float | None" = None) -> None:
        now = time.monotonic()
        gap = now - self._last
        if gap >= self.min_step_s:
            self._last = now
            self.emulator.advance(min(gap, self.max_gap_s))
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or len(msg.data) > 8:
            return
        for reply in self.emulator.handle(Frame(msg.arbitration_id, bytes(msg.data))):
            self._replies.append(can.Message(arbitration_id=reply.arbitration_id, data=reply.data,
                                             is_extended_id=False, timestamp=now))

    def _recv_internal(self, timeout: "float | None"):
        if self._replies:
            return self._replies.popleft(), False
        if timeout:  # nothing will arrive unless we send: a silent motor, so wait it out
            time.sleep(min(timeout, 0.05))
        return None, False

    def shutdown(self) -> None:
        self._replies.clear()
        super().shutdown()
