# LeRobotDataset on disk (codebase v3.0 as lerobot 0.6.1 writes it, or the hub's older v2.1),
# one episode per (episode, video key). Nothing is downloaded: point `path` at the dataset root
# (the folder holding meta/info.json). Relative paths resolve against this file's directory.
# Here: the real partial v2.1 Unitree G1 sample (info.json lists 100 episodes, only episode 29
# has files; the other 99 go to the build report as skipped).
sources:
  - kind: lerobot
    name: unitree_g1
    path: ../../shared/data/lerobot/lerobot_v21_unitree_g1_ep29
    embodiment: unitree_g1        # info.json's robot_type (Unitree_G1_Inspire) is kept in extra
    cameras: [cam_high]           # video keys, full (observation.images.cam_high) or last part; default: all
    # episodes: [29]              # episode indices to read; default: all with files on disk
    # tolerance_s: 1.0e-4         # video frame time vs parquet timestamp (lerobot's default)

pairs:
  k_seconds: [1.0, 2.0]           # k in seconds of real time (timestamps come from the parquet)
  per_episode: 16
  seed: 0

frames:
  size: 256
  aspect: squash
  format: jpg
  quality: 90
