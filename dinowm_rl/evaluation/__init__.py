"""Evaluation protocol (episodes, goals, budget), scoring, plots and videos."""
from dinowm_rl.evaluation.protocol import EvalEpisode, reset_to, sample_eval_episodes
from dinowm_rl.evaluation.runner import run_protocol
from dinowm_rl.evaluation.visualize import plot_losses, write_episode_video

__all__ = ["EvalEpisode", "plot_losses", "reset_to", "run_protocol", "sample_eval_episodes", "write_episode_video"]
