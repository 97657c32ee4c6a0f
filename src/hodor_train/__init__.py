"""Training of HODOR policies on slot-tree caches (`hodor train`); never imports `hodor_pre`.

- `config`: PolicyConfig (what rebuilds a policy) and TrainConfig (how it is trained).
- `data`: the cache as training and validation batches (in memory or streamed); `cache_io` reads it.
- `batch`: the `Batch` the loader produces and the policy reads, and `batch_to`.
- `normalize`: action and state normalisation, kept in the policy's buffers.
- `policy`: SlotTreePolicy, the slot-token transformer, with `from_pretrained`, `reset` and `select_action`.
- `train`: the training loop; `ema`: the moving average of its weights that checkpoints hold; `checkpoint`: the
  run folder and checkpoint files; `lerobot_files`: what makes a checkpoint folder one LeRobot loads too.
- `distributed`: data-parallel training under torchrun (ranks, devices, DDP, the loop's collectives).
"""
