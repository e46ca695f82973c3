# The paper's sizes (section 3, appendix C, table 6a): ISD = ResNet-18 (all 4 stages, 512 x 7 x 7 at
# 224 px, resized to 14 x 14 tokens) + depth patch tokens (patch 16), d = 256, 8 ST-Transformer
# blocks with 4 heads; FSD = InstructPix2Pix's UNet and frozen VAE, z as one cross-attention token.
# Weights are read from local paths, never downloaded: see README "Training skills".
init: pretrained
weights:
  instruct_pix2pix: weights/instruct-pix2pix   # folder with unet/ and vae/ (diffusers layout)
  resnet18: weights/resnet18.pth               # torchvision resnet18 ImageNet state_dict
seed: 0
max_steps: 100000
log_every: 50
ckpt_every: 2000
keep_checkpoints: 3
sample_every: 2000
sample_pairs: 4
isd:
  resnet_layers: 4
  tokens: 14
  depth: true
  depth_dim: 64
  dim: 256
  blocks: 8
  heads: 4
  skill_dim: 64        # the official code; the paper's table says 256
fsd:
  space: latent
  drop_image: 0.05
  drop_skill: 0.05
  drop_both: 0.05
  train_timesteps: 1000
  beta_schedule: scaled_linear   # Stable Diffusion's, which InstructPix2Pix keeps
  sample_steps: 20
optim:
  lr: 1.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.01
data:
  image_size: 224      # ResNet's 224 (7 x 7 features -> 14 x 14 tokens); the paper's table: 256
  batch_size: 32       # per GPU; the paper: 1024 in all
  num_workers: 8
