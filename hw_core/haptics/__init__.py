"""Haptics: from a predicted torque to the torque the operator feels. Pure (no zenoh, no CAN)."""
