"""Learning: the paper's network, PPO training, deterministic evaluation and checkpoints."""
