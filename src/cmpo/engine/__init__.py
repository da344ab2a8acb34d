"""The training engine shared by every algorithm: configs, run folders, logging, checkpoints."""
