# Image topics of ROS bags: ROS1 .bag, ROS2 bag directories (sqlite3 or mcap storage) and bare
# .mcap files. `path` is one bag or a directory searched recursively (sorted; a ROS2 bag directory
# counts as one bag). One episode per image topic per bag, or per run of messages with
# `split_gap_s`. Relative paths resolve against this file's directory.
# (The real Spot sample bags in ../../shared/data/rosbag read fine, but hold one message per topic,
# so no frame pair can be drawn from them: a build reports each as "episode too short".)
sources:
  - kind: rosbag
    name: teleop_bags
    path: ../data/rosbags         # your recordings
    embodiment: franka
    # topics: [/camera/color/image_raw/compressed]  # default: every Image and CompressedImage topic
    time: header                  # header.stamp (default) | log (time the message was recorded)
    split_gap_s: 2.0              # a new episode wherever the stamps jump by more than 2 s
    # depth_max_m: 5.0            # 16UC1 (mm) / 32FC1 (m) depth: 0..depth_max_m -> 0..255 grey

pairs:
  k_seconds: [1.0, 2.0]           # k in seconds of real (stamp) time
  per_episode: 16
  seed: 0

frames:
  size: 256
  aspect: squash
  format: jpg
  quality: 90
