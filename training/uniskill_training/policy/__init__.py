"""The policy stage: a diffusion policy conditioned on UniSkill skills (or, for the GCBC baseline,
on a goal image), trained by behaviour cloning on robot demos and evaluated in robosuite.

Laid out like diffusion_policy: ``config`` (typed settings), ``model`` (the policy: lerobot's
DiffusionPolicy + the frozen ISD that makes its conditioning), ``data`` (demo windows read with
lerobot's own LeRobotDataset), ``loop`` (the training workspace), ``rollout`` (evaluation).
"""
