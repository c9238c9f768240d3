"""Layer 3, the training driver: train, training curves, checkpoints, evaluation, the job."""
