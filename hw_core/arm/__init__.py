"""Arm control laws (pure) and the arm device (real CAN bus or emulated arm)."""
