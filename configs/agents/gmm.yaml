# The fitted GMM alone: no learning, a final evaluation only.
final_eval_episodes: 100
# No critic to inform; off as the finished runs in results/ recorded it.
time_aware: false
