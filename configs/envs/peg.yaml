# peg: env-specific defaults (noise sigma = 1 cm, sensor on, sparse reward)
noise: 0.01
sensor: true
reward: sparse
episode_steps: 300
# a demo from a file (--demos) must end this close to its target (m): the inserted peg ends ~2 cm below the observed rim
demo_tolerance: 0.05
