"""SAC-GMM: SAC adapting the skill's mixture, as one compiled training program.

Uses the skill, the RL code and the env API (`envs.base`); knows nothing of experiments.
  adapt      SAC's action as a change of the mixture (the action space)
  agents     the four models (gmm, sac, resgmm, sacgmm) as one decision over an env
  skill_fit  the env skill: SEDS fitted to expert demos, GMR velocity at a pose
  demo_file  a researcher's own demonstrations from an .npz / .csv file
  settings   the per-run numbers a sweep vmaps (noise, SAC hparams, delta scales)
  trainer    TrainConfig and the program: init, chunk (scan of iterations), evaluate
  policy     a trained agent as a pure per-control-step function for a robot's loop
"""
