# lever: env-specific defaults (noise sigma = 1 cm, sensor on, sparse reward)
noise: 0.01
sensor: true
reward: sparse
episode_steps: 300
