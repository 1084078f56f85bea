"""CAN half of the hardware layer: Damiao MIT protocol, motors, the motor bus, emulated motors.

Layers, each testable on its own:
- `protocol`: pure frame encode/decode (no I/O, no python-can).
- `motor`: one motor's configuration, bookkeeping and fault messages (pure).
- `emulator`: motor emulators and an emulated arm on a physical plant (pure, deterministic).
- `bus`: `MotorBus`, the only place that talks to a real python-can bus.
- `emulator_server`: serves an `ArmEmulator` on a python-can bus in a thread.

This package's __init__ imports nothing, so importing the pure layers never pulls in python-can.
"""
