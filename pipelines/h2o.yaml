# H2O (two hands and objects), read as released: PNG sequences per camera.
#   <path>/subject<N>/<h1|h2|k1|k2|o1|o2>/<seq>/cam<0..4>/rgb/000000.png   (1280x720, 30 fps)
#   <path>/label_split/action_{train,val,test}.txt                        (for `segments:`)
sources:
  - kind: h2o
    path: /data/h2o                 # edit: the folder holding subject1/ ... (subject1_ego/ works too)
    embodiment: human
    cameras: [cam4]                 # cam4 = egocentric head camera (default); cam0..cam3 are static
    # segments: train               # one episode per action segment of action_train.txt (language =
    #                               # the action name, e.g. "grab book"); unset = whole sequences
    # labels_dir: label_split

pairs:
  k_seconds: [1.0, 2.0]             # 30-60 frames at 30 fps (H2O has no clock; timestamps = frame / 30)
  per_episode: 8
  seed: 0

frames:
  size: 256
  aspect: squash
