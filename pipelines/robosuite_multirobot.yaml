# Scripted robosuite demos from `uniskill-data robosuite-demos` (docs/robosuite.md), read through
# the `lerobot` source: the same tasks done by six arms, for cross-embodiment prompt videos and
# behaviour-cloning demos. Make the datasets first, one per task and robot, e.g.
#
#   for robot in Panda Sawyer UR5e Kinova3 IIWA Jaco; do for task in Lift Door; do
#     uniskill-data robosuite-demos --task $task --robot $robot --episodes 50 \
#       --out robosuite_demos/${task,,}_${robot,,}
#   done; done
#   uniskill-data robosuite-demos --task Stack --robot Panda --episodes 50 --out robosuite_demos/stack_panda
#   uniskill-data robosuite-demos --task PickPlaceCan --robot Panda --episodes 50 --out robosuite_demos/pickplacecan_panda
#
# Relative paths resolve against this file's directory (so ../robosuite_demos is at the repo root).
# Only the third-person agentview camera is used: the wrist camera shows no embodiment.
sources:
  - kind: lerobot
    name: robosuite_lift_panda
    path: ../robosuite_demos/lift_panda
    embodiment: panda
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_lift_sawyer
    path: ../robosuite_demos/lift_sawyer
    embodiment: sawyer
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_lift_ur5e
    path: ../robosuite_demos/lift_ur5e
    embodiment: ur5e
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_lift_kinova3
    path: ../robosuite_demos/lift_kinova3
    embodiment: kinova3
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_lift_iiwa
    path: ../robosuite_demos/lift_iiwa
    embodiment: iiwa
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_lift_jaco
    path: ../robosuite_demos/lift_jaco
    embodiment: jaco
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_door_panda
    path: ../robosuite_demos/door_panda
    embodiment: panda
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_door_sawyer
    path: ../robosuite_demos/door_sawyer
    embodiment: sawyer
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_door_ur5e
    path: ../robosuite_demos/door_ur5e
    embodiment: ur5e
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_door_kinova3
    path: ../robosuite_demos/door_kinova3
    embodiment: kinova3
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_door_iiwa
    path: ../robosuite_demos/door_iiwa
    embodiment: iiwa
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_door_jaco
    path: ../robosuite_demos/door_jaco
    embodiment: jaco
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_stack_panda
    path: ../robosuite_demos/stack_panda
    embodiment: panda
    cameras: [observation.images.agentview]
  - kind: lerobot
    name: robosuite_pickplacecan_panda
    path: ../robosuite_demos/pickplacecan_panda
    embodiment: panda
    cameras: [observation.images.agentview]

pairs:
  k_seconds: [0.5, 1.5]           # episodes last 3-15 s at 20 fps
  per_episode: 16
  seed: 0

frames:
  size: 128                       # the demos are rendered at 128 px (robosuite-demos --size)
  aspect: squash
  format: jpg
  quality: 90
