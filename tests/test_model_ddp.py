"""DDP on CPU: two processes (gloo) training the dynamics on different batches stay identical."""

from __future__ import annotations

import os
import time

import numpy as np
import torch
import torch.multiprocessing as mp

from tests.helpers import free_port

STEPS = 3
TIMEOUT_S = 150


def _worker(rank: int, world_size: int, port: int, out_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank))
    import torch.distributed as dist

    from hw_core.model.train import WindowBatches, setup_distributed, train_stage
    from hw_core.model.world_model import WorldModel
    from tests.test_model_data import micro_config

    ctx = setup_distributed("cpu")
    try:
        cfg = micro_config()
        torch.manual_seed(cfg.seed)
        model = WorldModel(cfg)
        initial = torch.cat([p.detach().flatten() for p in model.dynamics.parameters()]).clone()
        # Each rank sees different data: only gradient averaging can keep the replicas equal.
        g = torch.Generator().manual_seed(100 + rank)
        rows = 24
        latents = torch.nn.functional.normalize(torch.randn(rows, 4, 8, 8, generator=g), dim=1)
        features = torch.randn(rows, 8 * cfg.dynamics.action_history, generator=g)  # command features
        batches = WindowBatches(latents, features, torch.randn(rows, 8, generator=g),
                                np.arange(rows - cfg.window), np.zeros(0, np.int64), cfg.window, 2,
                                ctx.device, seed=rank)
        torch.manual_seed(rank)  # and different noise per rank
        train_stage(model, "dynamics", batches, cfg.train_dynamics, STEPS, None, ctx, show_progress=False)
        final = torch.cat([p.detach().flatten() for p in model.dynamics.parameters()])
        torch.save({"initial": initial, "final": final}, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def test_two_cpu_processes_keep_identical_replicas(tmp_path):
    context = mp.start_processes(_worker, args=(2, free_port(), str(tmp_path)), nprocs=2,
                                 join=False, start_method="spawn")
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while not context.join(timeout=1.0):
            assert time.monotonic() < deadline, "DDP workers did not finish in time"
    finally:
        for process in context.processes:
            if process.is_alive():
                process.terminate()
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    torch.testing.assert_close(r0["initial"], r1["initial"], rtol=0, atol=0)
    assert not torch.equal(r0["final"], r0["initial"])  # it trained
    torch.testing.assert_close(r0["final"], r1["final"], rtol=0, atol=1e-7)
