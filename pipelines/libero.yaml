# LIBERO demonstrations, read as released (one HDF5 per task), no conversion to .npy first.
#   <path>/**/<TASK>_demo.hdf5 : data/demo_<i>/obs/{agentview_rgb, eye_in_hand_rgb} (T,128,128,3),
#                                actions (T,7), obs/{ee_states, gripper_states, joint_states}, ...
# Frames are stored rotated 180 degrees (robosuite's OpenGL convention) and emitted upright.
sources:
  - kind: libero
    path: /data/libero/libero_90    # edit: a suite folder, a folder of suites, or one .hdf5
    embodiment: franka
    cameras: [agentview]            # agentview (default) | eye_in_hand
    # state_keys: [ee_states, gripper_states]   # obs/<key> concatenated into the state (default)
    # chunk_frames: 64                          # frames per HDF5 read

pairs:
  k_seconds: [1.0, 2.0]             # 20-40 steps at 20 Hz
  per_episode: 8
  seed: 0

frames:
  size: 128                         # LIBERO renders at 128x128
  aspect: squash
