"""What a multi-task algorithm's training loop shares: its callbacks (``callbacks``), the iteration
record (``record``), rollout buffers (``buffers``), VecEnv wrappers (``vec_env``), observation
layouts over several tasks (``observations``) and every task's normalisation (``normalization``)."""
