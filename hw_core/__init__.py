"""Libraries the HapticWorld processes share. Never imports processes/ or tools/."""
