"""Host loops, evaluation, checkpoints and run directories of the deep agents."""
