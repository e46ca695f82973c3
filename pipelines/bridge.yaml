# BridgeData V2, raw release, read as released.
#   <path>/.../<date>/raw/traj_group<k>/traj<n>/images<i>/im_<t>.jpg (640x480, 5 Hz),
#   obs_dict.pkl, policy_out.pkl (T-1 actions), lang.txt
# The pickles are loaded with a restricted unpickler (plain numpy/builtin data only): a pickle that
# names anything else is refused, recorded in the build report, and never run.
sources:
  - kind: bridge
    path: /data/bridge_data_v2/raw  # edit: any folder above the raw/traj_group*/ folders
    embodiment: widowx
    cameras: [images0]              # images0 (default), images1, images2, ...
    state_key: auto                 # full_state when present (as the official converter), else state

pairs:
  k_seconds: [1.0, 2.0]             # 5-10 steps at 5 Hz
  per_episode: 8
  seed: 0

frames:
  size: 256
  aspect: squash
