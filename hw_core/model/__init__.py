"""The world model: frames and 8 joint torques from commanded joint positions, at 10 Hz.

One model part per file:
  config.py       ModelConfig dataclasses; presets `tiny` (CPU, ≥ 10 Hz) and `iws` (~33 M, GPU)
  schedule.py     the discrete sigmoid noise schedule and the two-time consistency map
  blocks.py       convs, norms, FiLM, residual blocks, spatial / causal temporal attention
  autoencoder.py  stage 1: conv encoder → L2-normalised 4-channel latent; consistency decoder
  dynamics.py     stage 2: action-conditioned consistency model over a window of latents
  torque_head.py  the torque readout from the dynamics' widest mid-stack features
  world_model.py  the whole model, its normalisation and its file
  dataset.py      MCAP play episodes → cached 10 Hz training set
  train.py        training loops (CPU, GPU, torchrun/DDP), checkpoints, resume
  rollout.py      the inference path: one sliding-window step at a time
  evaluate.py     torque RMSE and open-loop PSNR on held-out episodes

Pure: no zenoh, no python-can; only dataset.py reads MCAP (through hw_core.data). It imports
nothing of the layers above it (the predictor that wraps it, the benchmarks): its benchmark is
hw_core/bench/model.py.
"""

from hw_core.model.config import ModelConfig, get_config, iws, tiny
from hw_core.model.world_model import WorldModel, load_world_model, save_world_model

__all__ = ["ModelConfig", "WorldModel", "get_config", "iws", "load_world_model", "save_world_model", "tiny"]
