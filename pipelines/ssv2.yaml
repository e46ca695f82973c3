# Something-Something V2, read as released: no conversion to mp4 first.
#   <path>/20bn-something-something-v2/<id>.webm   (or the .webm files directly in <path>)
#   <path>/labels/something-something-v2-{labels,train,validation,test}.json
# One episode per video of `split`; language = the filled-in label ("Pushing a pen from left to
# right"); the bracketed template, its index and the placeholders are kept as labels.
sources:
  - kind: ssv2
    path: /data/ssv2                # edit: the folder holding labels/ and the videos
    embodiment: human
    split: train                    # train | validation | test (test has no labels)
    # videos_dir: 20bn-something-something-v2
    # labels_dir: labels
    # templates:                    # keep only these templates (as in labels.json; brackets optional)
    #   - "Pushing [something] from left to right"
    #   - "Pulling [something] from left to right"
    skip_front: 0.4                 # as the official code: never anchor a pair in the first 40% of a clip
    # max_episodes: 100             # for a quick look

pairs:
  k_seconds: [1.0, 2.0]             # k in real seconds (SSv2 is ~12 fps: 12-24 frames)
  per_episode: 8
  seed: 0

frames:
  size: 256
  aspect: squash                    # what the official code does (SSv2 is 240 px high, width varies)
  format: jpg
  quality: 90
