"""Helper of tests/training/test_distributed.py, run alone or under torchrun: a few data-parallel RQ-VAE steps.

    python ddp_step_worker.py WINDOWS.npy OUT_DIR STEPS DEAD_CODE_THRESHOLD [MICRO_BATCH]

Every step trains on the same global batch (all windows of WINDOWS.npy) through the training code
(core/training/trainer.py, core/training/distributed.py). Writes ``OUT_DIR/rank<r>.safetensors``: the gradients of the
first step (``grad.<name>``) and the final weights and buffers (``state.<name>``).
"""

import sys
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

from speech_gestures.core.training.distributed import no_sync, process_group, rank_chunks, wrap
from speech_gestures.core.training.trainer import _Objective, _vae_loss
from speech_gestures.models.config import RQVAEConfig
from speech_gestures.models.rqvae import RQVAE


def main() -> None:
    windows, out, steps, threshold = np.load(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    micro = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    torch.set_num_threads(1)
    cfg = RQVAEConfig(hidden=(16, 16, 16), attn_blocks=1, res_blocks=1, codebook_size=32,
                      dead_code_threshold=threshold)
    with process_group() as world:
        torch.manual_seed(0)
        model = RQVAE(cfg)
        # A codebook already initialised (the same seeded one everywhere): the first step's
        # assignments then do not depend on which rank drew the initial sample.
        model.quantizer.initted.fill_(True)
        optim = torch.optim.AdamW(model.parameters(), lr=1e-3)
        step = wrap(_Objective(model, _vae_loss), world, torch.device("cpu"))
        idx = np.arange(len(windows))
        grads = {}
        for s in range(steps):
            optim.zero_grad(set_to_none=True)
            chunks = rank_chunks(idx, world, micro)
            with model.quantizer.accumulate_updates():
                for k, (chunk, weight) in enumerate(chunks):
                    with no_sync(step, k == len(chunks) - 1):
                        (step(torch.from_numpy(windows[chunk]))[0] * weight).backward()
            if s == 0:
                grads = {f"grad.{n}": p.grad.clone() for n, p in model.named_parameters()}
            optim.step()
        state = {f"state.{n}": t.clone() for n, t in model.state_dict().items()}
        out.mkdir(parents=True, exist_ok=True)
        save_file({**grads, **{k: v.float() if v.dtype == torch.bool else v for k, v in state.items()}},
                  str(out / f"rank{world.rank}.safetensors"))


if __name__ == "__main__":
    main()
