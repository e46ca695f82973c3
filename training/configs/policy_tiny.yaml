# Small enough for 2 CPU cores: 64 px images (crop 56) and a narrow 1-D UNet. The architecture is
# lerobot's DiffusionPolicy; only the sizes differ. Tests shrink it further with --set.
conditioning: skill
max_steps: 2000
log_every: 10
ckpt_every: 500
image_size: 64
crop: 56
horizon: 16
n_action_steps: 8
skill_k: 20
batch_size: 16
num_workers: 1
net:
  down_dims: [64, 128]
  diffusion_step_embed_dim: 32
  spatial_softmax_num_keypoints: 16
