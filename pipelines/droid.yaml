# DROID, raw release (gs://gresearch/robotics/droid_raw), read as released.
#   <path>/<LAB>/{success,failure}/<date>/<time>/metadata_<uuid>.json, trajectory.h5,
#                                               recordings/MP4/<serial>.mp4
# One episode per (trajectory, camera). Timestamps come from trajectory.h5's camera capture times
# (the MP4s claim 60 fps; control runs at 15 Hz). Actions and state come from trajectory.h5.
# (DROID's LeRobot port is read with `kind: lerobot` instead.)
sources:
  - kind: droid
    path: /data/droid_raw           # edit: the folder holding the lab folders (or one lab folder)
    embodiment: franka
    cameras: [ext1]                 # wrist | ext1 | ext2 (through the metadata's *_cam_serial); ext1 as official
    success_only: true              # as the official code: only <LAB>/success/
    # annotations: aggregated-annotations-030724.json  # uuid -> language_instruction1..3; relative to `path`
    #                                                 # without it, language = metadata current_task
    # action_keys: [action/cartesian_position, action/gripper_position]                  # default
    # state_keys: [observation/robot_state/cartesian_position, observation/robot_state/gripper_position]

pairs:
  k_seconds: [1.0, 2.0]             # 15-30 steps at 15 Hz
  per_episode: 8
  seed: 0

frames:
  size: 256
  aspect: squash
