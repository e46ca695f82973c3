# The quickstart pipeline (`make demo`): a human and a robot doing the same task, from the
# UniSkill project page (../shared/data, if present), plus clips generated on first run.
# Relative paths resolve against this file's directory.
sources:
  - kind: video_folder            # every mp4/webm/mkv/avi/mov under `path`
    name: human_prompt
    path: ../../shared/data/video
    glob: "*human*"               # only the human clip
    embodiment: human
  - kind: video_folder
    name: robot_prompt
    path: ../../shared/data/video
    glob: "*robot*"
    embodiment: franka
  - kind: video_folder
    name: generated
    path: ../demo_out/generated   # written by `make demo` on first run
    embodiment: synthetic

pairs:
  k_seconds: [1.0, 2.0]           # the paper's pretraining range, in seconds of real time
  per_episode: 16                 # random pairs per episode (or `stride: S`, or `sliding: true`)
  seed: 0

frames:
  size: 256                       # stored frames are size x size
  aspect: squash                  # squash (official code) | center_crop | pad
  format: jpg                     # jpg | png (lossless)
  quality: 90

shards:
  max_bytes: 4000000              # small shards so the demo shows several
