# door: env-specific defaults (noise sigma = 1 cm, sensor on, sparse reward)
noise: 0.01
sensor: true
reward: sparse
episode_steps: 300
# a demo from a file (--demos) must end this close to its target (m): the opened handle ends ~11 cm from its start
demo_tolerance: 0.15
