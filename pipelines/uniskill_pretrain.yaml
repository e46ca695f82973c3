# The UniSkill (CoRL 2025) pretraining mix: human video (Something-Something V2, H2O) and robot
# video (DROID, BridgeV2, LIBERO), all as released, built into one manifest.
#
# k is given in seconds per source (the paper draws k from 1.0-2.0 s and converts it with each
# source's own frame rate: 12-24 frames for SSv2, 30-60 for H2O, 15-30 for DROID, 5-10 for
# Bridge, 20-40 for LIBERO). Frames are stored once, so a loader in `random` mode
# (PairDataset(mode="random")) redraws k every iteration, as the paper does; the pairs built here
# are the fixed replay list.
#
# Edit the paths, then: uniskill-data build pipelines/uniskill_pretrain.yaml --out /data/uniskill_pretrain
sources:
  - kind: ssv2
    path: /data/ssv2
    embodiment: human
    split: train
    skip_front: 0.4                   # official code: no pair starts in the first 40% of a clip
    pairs: {k_seconds: [1.0, 2.0]}
  - kind: h2o
    path: /data/h2o
    embodiment: human
    cameras: [cam4]                   # the egocentric camera
    pairs: {k_seconds: [1.0, 2.0]}
  - kind: droid
    path: /data/droid/raw
    embodiment: franka
    cameras: [ext1]                   # the official code's camera
    success_only: true
    pairs: {k_seconds: [1.0, 2.0]}
  - kind: bridge
    path: /data/bridge/raw
    embodiment: widowx
    cameras: [images0]
    pairs: {k_seconds: [1.0, 2.0]}
  - kind: libero
    path: /data/libero
    embodiment: franka
    cameras: [agentview]
    pairs: {k_seconds: [1.0, 2.0]}

pairs:
  k_seconds: [1.0, 2.0]
  per_episode: 8
  seed: 0

frames:
  size: 256                           # the paper's pretraining resolution
  aspect: squash                      # what the official code does
  format: jpg
  quality: 90

shards:
  max_bytes: 268435456                # 256 MiB: many shards, so loaders spread over workers and ranks
