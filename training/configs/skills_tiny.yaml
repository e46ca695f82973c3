# Small enough for 2 CPU cores: 64 px pairs, ResNet-18's first two stages (128 x 8 x 8 tokens),
# a 2-block ST-Transformer of width 64, and the diffusion in PIXEL space (no VAE) with a small
# UNet. The architecture is the paper's; only the sizes differ. Tests run it with init=random.
init: pretrained
weights:
  resnet18: weights/resnet18.pth   # pixel space needs no InstructPix2Pix checkpoint
seed: 0
max_steps: 2000
log_every: 10
ckpt_every: 200
keep_checkpoints: 2
sample_every: 200
sample_pairs: 4
isd:
  resnet_layers: 2
  tokens: 8
  depth: true
  depth_dim: 16
  dim: 64
  blocks: 2
  heads: 4
  skill_dim: 16
fsd:
  space: pixel
  unet:
    block_out_channels: [32, 64, 64]
    cross_attention: [false, false, true]   # attention only at 16 x 16: at 64 x 64 it would dominate
    layers_per_block: 1
    cross_attention_dim: 64
    attention_head_dim: 8
    norm_num_groups: 8
  vae:   # used only with fsd.space=latent and init=random
    block_out_channels: [16, 32]   # 64 px -> 32 x 32 latents
    latent_channels: 4
    layers_per_block: 1
    norm_num_groups: 8
  train_timesteps: 1000
  beta_schedule: squaredcos_cap_v2   # cosine: better than SD's scaled_linear for pixels
  sample_steps: 10
optim:
  lr: 3.0e-4
  warmup_steps: 50
data:
  image_size: 64
  batch_size: 8
  num_workers: 1
  shuffle_buffer: 200
