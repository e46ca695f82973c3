# The paper's policy settings (section 3.3, appendix C): 128 px images with a random 116 crop,
# observation horizon 2, prediction horizon 16, action horizon 8, DDIM with 20 steps at inference,
# Adam(W) lr 1e-4 with weight decay 0.01, skill interval k = 20 frames, colour jitter on the ISD's inputs.
conditioning: skill
max_steps: 50000
image_size: 128
crop: 116
n_obs_steps: 2
horizon: 16
n_action_steps: 8
skill_k: 20
augment: true
lr: 1.0e-4
weight_decay: 0.01
batch_size: 64
pretrained_backbone: null   # a local resnet18 .pth, or null (random init, with a warning)
