# The fitted GMM alone: no learning, a final evaluation only.
final_eval_episodes: 100
