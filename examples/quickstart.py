"""ERP-BPNN on the three reachers in a few lines, composed with an SB3 callback of your own.

python examples/quickstart.py
"""

from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from sb3_erp import PAPER_HYPERPARAMS, ERPCallback, MultiTaskPPO, StopTrainingOnEpisodes
from sb3_erp.envs import make_reacher_tasks


class PrintSwitches(BaseCallback):
    """A user's own callback: report every change of the trained task."""

    def _on_training_start(self) -> None:
        self.last_task = None

    def _on_rollout_start(self) -> None:
        history = self.model.history
        if history and history[-1]["task"] != self.last_task:
            self.last_task = history[-1]["task"]
            print(f"iteration {history[-1]['iteration']}: trained {self.model.task_names[self.last_task]}")

    def _on_step(self) -> bool:
        return True


envs = make_reacher_tasks(n_envs=8, seed=0)  # 2-, 3- and 4-DoF arms, observations padded to 16 values
model = MultiTaskPPO("BPNNPolicy", envs, seed=0, **PAPER_HYPERPARAMS)  # the paper's reacher settings
model.learn(
    total_timesteps=10**9,
    callback=[
        ERPCallback(window=5),
        StopTrainingOnEpisodes(2000),
        PrintSwitches(),
        CheckpointCallback(50_000, "runs/quickstart"),
    ],
)
print("last iteration:", {k: model.history[-1][k] for k in ("iteration", "episodes", "task", "return", "erp")})
model.save("runs/quickstart/model")
