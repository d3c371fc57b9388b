# The button's config layer (what configs/envs/<env>.yaml is for a built-in env; found beside
# the env module): the expert presses in ~20 steps, so 3 windows of 32 steps are an episode,
# and 32 x 32 depth images see the 10 mm cap at a tenth of a 64 x 64 image's update cost.
noise: 0.01
sensor: true
reward: sparse
episode_steps: 96
image_size: 32
