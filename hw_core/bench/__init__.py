"""Benchmarks: scripts that print figures (tables, or one JSON object with --json).

  pipeline.py  tick jitter, deadline misses, zenoh vs UDP hop, logger throughput (a rig)
  haptics.py   CAN loop rate and jitter, prediction → wire latency per filter (a rig)
  latency.py   leader command → torque on the wire, inference local and remote (a rig)
  model.py     world-model step latency, parameter counts, training speed (no rig)

A benchmark that needs a rig starts the supervisor as a process (`python -m processes.supervisor`,
as the supervisor starts its children); hw_core never imports tools/ or processes/.
"""
